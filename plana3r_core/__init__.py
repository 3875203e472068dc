"""Plana3R core library: model, geometry, rendering, plane merging, exports, metrics and training.

Importing this package is cheap and side-effect free: no native module is loaded, no file is written and
no logging is configured.
"""

__version__ = "0.1.0"
