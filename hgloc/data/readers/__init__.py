"""Dataset readers, each a :class:`~hgloc.data.readers.base.SceneSource`.

7-Scenes (folders and official zips), Cambridge Landmarks, COLMAP models, pose lists and
12-Scenes, each registering its format's descriptor (:mod:`~hgloc.data.readers.registry`);
folder/zip access (:mod:`~hgloc.data.readers.access`), the registry's answers and format
detection (:mod:`~hgloc.data.readers.formats`) and the pose-file formats
(:mod:`~hgloc.data.readers.posefile`). Torch-free.
"""
