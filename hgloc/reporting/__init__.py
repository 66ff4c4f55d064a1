"""Every table and plot hgloc shows.

The tables are :mod:`~hgloc.reporting.tables`, the plots :mod:`~hgloc.reporting.plots`.
"""
