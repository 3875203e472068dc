"""What enters a reconstruction: the uploaded images and their intrinsics, made ready for the network.

- `intrinsics`: the one `Intrinsics` type and its checks (the API's upload validation uses it too);
- `resolution`: the bound on the per-view output size (large uploads are resized first, K with them);
- `preprocess`: resize/crop to the network size, and the exact pixel mapping back to the upload.
"""
