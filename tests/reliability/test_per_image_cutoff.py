"""Formerly an open issue, fixed in service/ (per-part byte counter). Run alone with

    .venv/bin/pytest tests/reliability/test_per_image_cutoff.py

Before the fix: the per-image byte limit (`max_image_bytes`) is checked only after Starlette has parsed the
whole multipart body (file parts are spooled to a temp file); only the whole-request cap (`max_images *
max_image_bytes + 1 MiB`, 321 MiB with the defaults) cuts a body off while it streams in. So one oversized
image inside the request cap is received whole before the 413. Expected: the upload is cut off soon after
the image passes `max_image_bytes` (a per-part counter in the multipart parser).
"""

from __future__ import annotations

import pytest
from rel_helpers import report, stack_env, start_api
from test_security import _kernel_buffers, _status, _stream_upload


@pytest.fixture()
def big_cap_api(redis_srv, data_dir, tmp_path):
    # 1 MiB per image, 64 images: request cap 65 MiB
    env = stack_env(
        redis_srv.url, data_dir, PLANA3R_MAX_IMAGE_BYTES=str(1024 * 1024), PLANA3R_MAX_IMAGES="64"
    )
    api = start_api(env, tmp_path / "api.log")
    yield api
    api.stop()


def test_one_oversized_image_is_cut_off_while_streaming(big_cap_api):
    image = 60 * 1024 * 1024  # one 60 MiB image part, inside the 65 MiB request cap
    st = _stream_upload(big_cap_api.url, total=image, declared=None)
    bound = 1024 * 1024 + _kernel_buffers() + 1024 * 1024
    report("per_image_cutoff", image_bytes=image, client_bytes_pushed=st["sent"], bound=bound)
    assert st["sent"] < bound, (st["sent"], bound)  # today: all 60 MiB are taken in, and no answer yet
    assert _status(st["answer"]) == 413, st["answer"][:300]
