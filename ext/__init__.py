"""The planar splatting extension: native (C++/OpenMP and CUDA) kernels, their loader, and a torch twin.

Importing this package never builds or loads the native module; that happens on the first compiled call.
"""
