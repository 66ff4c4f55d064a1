"""Every table (:mod:`~hgloc.reporting.tables`) and plot (:mod:`~hgloc.reporting.plots`) hgloc shows."""
