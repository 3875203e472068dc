"""Validation of an upload before anything is queued: images (format, size, pixel count, decode; JPEG,
PNG, WebP and HEIC/HEIF through pillow-heif), intrinsics (`plana3r_core.inputs.intrinsics`: finite, focal
lengths in range, principal point inside the image) and options.

Sizes are those of the upright image (EXIF orientation applied: `plana3r_core.inputs.photo`, the rule the
worker and the CLI load images by), so given intrinsics and the scale hint's pixels (`check_scale_hint`)
are checked against the pixels they refer to.

Every failure raises `ProblemError` with a stable type; nothing here touches Redis or the filesystem.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from typing import Any, BinaryIO

from PIL import Image
from pydantic import ValidationError

from jobs.settings import Settings
from plana3r_core.inputs.intrinsics import Intrinsics, IntrinsicsError
from plana3r_core.inputs.photo import open_image, upright_size
from plana3r_core.options import ReconstructOptions, ScaleHintError, describe_errors
from service.png_check import png_data_complete
from service.problems import ProblemError

FORMATS = {"JPEG": "jpg", "PNG": "png", "WEBP": "webp", "HEIF": "heic"}
KINDS = "JPEG, PNG, WebP or HEIC"
ACCEPTED_CONTENT_TYPES = {
    "image/jpeg",
    "image/jpg",
    "image/pjpeg",
    "image/png",
    "image/webp",
    "image/heic",
    "image/heif",
    "application/octet-stream",
    "",
}
HEIF_BRANDS = {b"heic", b"heix", b"heim", b"heis", b"hevc", b"hevx", b"mif1", b"msf1"}
CHUNK = 1024 * 1024
_JSON_LIMITS = "nested too deeply or a number with too many digits"


@dataclass
class ImageIn:
    data: bytes
    ext: str
    width: int
    height: int


def read_limited(f: BinaryIO, limit: int, index: int) -> bytes:
    """Read an uploaded part in chunks, stopping as soon as it passes `limit` bytes."""
    buf = bytearray()
    while True:
        chunk = f.read(CHUNK)
        if not chunk:
            break
        buf += chunk
        if len(buf) > limit:
            raise ProblemError(
                "payload-too-large", f"image {index} is larger than {limit} bytes", limit=limit
            )
    return bytes(buf)


def check_image(data: bytes, content_type: str | None, index: int, settings: Settings) -> ImageIn:
    """Identify the format from the bytes, check the pixel count from the header, then decode fully."""
    ctype = (content_type or "").split(";")[0].strip().lower()
    if ctype not in ACCEPTED_CONTENT_TYPES:
        raise ProblemError("unsupported-media-type", f"image {index}: content type {ctype!r} is not {KINDS}")
    if not data:
        raise ProblemError("invalid-image", f"image {index} is empty (0 bytes)", index=index)
    with warnings.catch_warnings():
        # our own pixel cap (below) applies; PIL's bomb error (2x its own threshold) stays as a backstop
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            img = open_image(data, formats=list(FORMATS))  # reads the header only
        except Image.DecompressionBombError as exc:
            raise ProblemError("image-too-large", f"image {index}: {exc}", index=index) from None
        except Exception:
            if _sniff(data):  # the bytes claim a format we accept, but the header is broken
                raise ProblemError(
                    "invalid-image", f"image {index} is a damaged {_sniff(data)} file", index=index
                ) from None
            raise ProblemError(
                "unsupported-media-type", f"image {index} is not a {KINDS} image", index=index
            ) from None
    with img:
        w, h = img.size
        try:
            up_w, up_h = upright_size(img)  # the EXIF orientation is applied before anything uses the image
        except Exception:  # a damaged EXIF block
            raise ProblemError(
                "invalid-image", f"image {index} has a damaged EXIF block", index=index
            ) from None
        if w * h > settings.max_image_pixels:
            raise ProblemError(
                "image-too-large",
                f"image {index} is {w}x{h} = {w * h} pixels, more than {settings.max_image_pixels}",
                index=index,
            )
        if min(w, h) < settings.min_image_side:
            raise ProblemError(
                "invalid-image",
                f"image {index} is {w}x{h}; both sides must be >= {settings.min_image_side}",
                index=index,
            )
        fmt = img.format or ""
        mode = img.mode  # the file's own mode (a JPEG draft below may change the decoded one)
        if mode not in ("RGB", "RGBA", "L", "LA", "P", "I;16", "I", "CMYK", "YCbCr"):
            raise ProblemError("invalid-image", f"image {index} has unsupported pixel mode {mode}")
        if fmt == "JPEG":
            # Decode every entropy-coded block (libjpeg walks the whole Huffman stream whatever the output
            # size, so truncated or corrupt data still fails), but with the DCT scaled to 1/8 and, for a
            # colour JPEG, only the luma plane taken to pixels: ~1.3 ms instead of ~2.6 ms for 640x480.
            img.draft("L" if mode == "RGB" else mode, (max(1, w // 8), max(1, h // 8)))
        try:
            # a PNG proven complete by the inflate-only check needs no pixels; any other file is decoded
            # (truncated or corrupt data fails here)
            if not (fmt == "PNG" and png_data_complete(data)):
                img.load()
        except Exception as exc:
            raise ProblemError(
                "invalid-image", f"image {index} cannot be decoded ({type(exc).__name__})", index=index
            ) from None
        try:  # the EXIF orientation is applied before anything uses the image (pixel count, min side: same)
            up_w, up_h = upright_size(img, (w, h))
        except Exception:
            raise ProblemError(
                "invalid-image", f"image {index} has a damaged EXIF block", index=index
            ) from None
    return ImageIn(data=data, ext=FORMATS[fmt], width=up_w, height=up_h)


def _sniff(data: bytes) -> str:
    if data[:3] == b"\xff\xd8\xff":
        return "JPEG"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "PNG"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WebP"
    if data[4:8] == b"ftyp" and data[8:12] in HEIF_BRANDS:
        return "HEIC"
    return ""


def parse_intrinsics(raw: str | None, images: list[ImageIn]) -> list[dict | None] | None:
    """One {fx, fy, cx, cy} object for all images, or a list with one per image (null: that view's K is the
    worker's to find), in pixels of the upright images.  Optional for every model: without it the worker
    takes each view's K from its EXIF, else the network's field of view (FoV models) or the prior
    (`plana3r_core.inputs.photo.photo_intrinsics`)."""
    if raw is None or raw.strip() == "":
        return None
    try:
        value = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise ProblemError("invalid-intrinsics", f"intrinsics is not valid JSON: {exc.msg}") from None
    except (ValueError, RecursionError):  # a number with too many digits, nesting too deep
        raise ProblemError("invalid-intrinsics", f"intrinsics is not usable JSON: {_JSON_LIMITS}") from None
    if isinstance(value, dict):
        items = [value] * len(images)
    elif isinstance(value, list):
        if len(value) != len(images):
            raise ProblemError(
                "invalid-intrinsics",
                f"{len(value)} intrinsics given for {len(images)} images: "
                "give one object for all or one per image",
            )
        items = value
    else:
        raise ProblemError("invalid-intrinsics", "intrinsics must be an object or a list of objects")
    out = [
        None if item is None else _check_k(item, img, k)
        for k, (item, img) in enumerate(zip(items, images, strict=True))
    ]
    return None if all(k is None for k in out) else out


def _check_k(item: Any, img: ImageIn, k: int) -> dict[str, float]:
    """One K: the library's `Intrinsics` rules (finite, focal range, principal point inside), as a 422."""
    try:
        return Intrinsics.from_mapping(item, k).checked(img.width, img.height, k).as_dict()
    except IntrinsicsError as exc:
        raise ProblemError("invalid-intrinsics", str(exc)) from None


def parse_options(raw: str | None, settings: Settings) -> ReconstructOptions:
    if raw is None or raw.strip() == "":
        opts = ReconstructOptions()
    else:
        try:
            value = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise ProblemError("invalid-options", f"options is not valid JSON: {exc.msg}") from None
        except (ValueError, RecursionError):  # a number with too many digits, nesting too deep
            raise ProblemError("invalid-options", f"options is not usable JSON: {_JSON_LIMITS}") from None
        if not isinstance(value, dict):
            raise ProblemError("invalid-options", "options must be a JSON object")
        try:
            opts = ReconstructOptions.model_validate(value)
        except ValidationError as exc:
            raise ProblemError("invalid-options", f"options: {describe_errors(exc)}") from None
    if opts.model not in settings.models:
        raise ProblemError(
            "invalid-options",
            f"model {opts.model!r} is not served here (available: {', '.join(settings.models)})",
        )
    return opts


def check_scale_hint(options: ReconstructOptions, images: list[ImageIn]) -> None:
    """options.scale against the uploaded images (view count, known-distance pixels inside their view):
    the library's `ScaleHint.check_views`, as a 422 naming the field."""
    if options.scale is None:
        return
    try:
        options.scale.check_views([(img.width, img.height) for img in images])
    except ScaleHintError as exc:
        raise ProblemError("invalid-options", f"options.{exc}") from None
