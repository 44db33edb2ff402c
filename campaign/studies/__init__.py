"""Studies of the solver: the accuracy-cost study, the stress sweep and the seeded
random design families they draw from. They analyse designs; they write nothing
themselves (the CLI modules write their outputs).
"""
