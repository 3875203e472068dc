"""The plane stage: primitives → plane instances → per-view labels, depth and normals.

- `stage`: `build_planes`, the stage itself (merge, then segment every view), called by the pipeline;
- `merge`: primitives → plane instances (two symmetric passes);
- `segment`: an id render of the snapped primitives → labels, depth and normal maps;
- `palette`: the fixed colour of each plane id (segmentation PNGs, PLY).
"""
