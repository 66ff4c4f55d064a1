"""hgloc's utilities: what every stage uses and no user needs to import by name.

Atomic writes (:mod:`hgloc.core.atomic`), the ownership record of outputs
(:mod:`hgloc.core.ownership`), folder locks (:mod:`hgloc.core.locks`), progress bars and
lines (:mod:`hgloc.core.progress`), devices (:mod:`hgloc.core.devices`), lazy imports
(:mod:`hgloc.core.lazy`), shape checks (:mod:`hgloc.core.shapes`), the error classes
(:mod:`hgloc.core.errors`) and the option machinery every config declares its fields with
(:mod:`hgloc.core.options`). The domain modules users import (geometry, metrics, losses,
views, paper) stay at the top of hgloc/.
"""
