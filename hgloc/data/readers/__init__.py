"""Dataset readers: 7-Scenes (folders and official zips), Cambridge Landmarks, COLMAP models and
pose lists, each a :class:`~hgloc.data.readers.base.SceneSource`; folder/zip access
(:mod:`~hgloc.data.readers.access`), format detection (:mod:`~hgloc.data.readers.formats`) and
the pose-file formats (:mod:`~hgloc.data.readers.posefile`). Torch-free."""
