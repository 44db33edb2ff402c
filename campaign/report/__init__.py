"""Presentation: summaries of a store, figures, the HTML report and the exports
(outline SVG/DXF, design YAML, VTU). Reads stores; never runs a campaign.
"""
