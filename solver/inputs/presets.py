"""Named fidelity presets, chosen from the measured accuracy-cost front (docs/accuracy.md).

Each preset is a complete ``fidelity`` section; ``standard`` is also the default of
:class:`solver.inputs.scene.Fidelity`: of the settings that converge on all 226 stress designs
it is the most accurate within 15 % of the fastest (p90 curve distance 0.97 % of the
path, 6.6x smaller than 3 points at 20 load steps for at most the same time); its
``turn_tol`` (the traced path refined where it turns by more than 5 deg) keeps the shape
terms of the objective within a few per cent of a 40-step analysis. ``draft`` is the same
without the turn control: every faster candidate (3 points; 6 points plain or with 5 plain
steps) failed a stress design
(docs/accuracy.md).
``ccm-campaign accuracy`` re-measures them; the rules that pick them are in
:mod:`campaign.studies.accuracy`.
"""

PRESETS = {
    "draft": {"quadrature": 12, "gradient_correction": True, "load_steps": 5, "residual_tol": 1e-6,
              "max_newton_iterations": 25, "turn_tol": 0.0, "subcell": 0},
    "standard": {"quadrature": 12, "gradient_correction": True, "load_steps": 5, "residual_tol": 1e-6,
                 "max_newton_iterations": 25, "turn_tol": 5.0, "subcell": 0},
    "paper": {"quadrature": 25, "gradient_correction": False, "load_steps": 10, "residual_tol": 1e-6,
              "max_newton_iterations": 25, "turn_tol": 5.0, "subcell": 0},
}
