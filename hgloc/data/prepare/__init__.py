"""``hgloc prepare``: datasets into HDF5 shards.

:mod:`~hgloc.data.prepare.pipeline` (checks, locks, the scenes),
:mod:`~hgloc.data.prepare.scene_job` (one scene: plan, shard reuse, manifest),
:mod:`~hgloc.data.prepare.workers` (decode and rescale), :mod:`~hgloc.data.prepare.guard`
(full-disk-safe HDF5 writes), :mod:`~hgloc.data.prepare.stats` (mean/std, default beta),
:mod:`~hgloc.data.prepare.schema` (the manifest and shard schema), :mod:`~hgloc.data.prepare.config`
(``PrepareConfig``).
"""
