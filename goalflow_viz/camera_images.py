"""The current frame's camera images for display: read as stored, checked by header, never decoded.

A display-only camera that is missing or unreadable degrades the scene (it is left out with a warning) instead of
failing it. A camera the model needs fails the scene here, with the one error line the encoder would give, so the
user does not read a "left out" warning before it.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping

from goalflow_core.data.sensors import decode_jpeg_rgb
from goalflow_core.data.types import Camera
from goalflow_core.errors import CorruptLogError, GoalflowError


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a JPEG's SOF header, without decoding the image."""
    if data[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG file (no SOI marker)")
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7 or marker == 0xFF:
            i += 1 if marker == 0xFF else 2
            continue
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height = int.from_bytes(data[i + 5 : i + 7], "big")
            width = int.from_bytes(data[i + 7 : i + 9], "big")
            return width, height
        i += 2 + length
    raise ValueError("JPEG has no SOF header")


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk (the first chunk, right after the 8-byte signature)."""
    if data[:8] != PNG_SIGNATURE:
        raise ValueError("not a PNG file (no PNG signature)")
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise ValueError("PNG has no IHDR header")
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def image_header(data: bytes) -> tuple[str, int, int]:
    """(media type, width, height) of an encoded camera image, from its header only.

    Camera files are JPEGs by NAVSIM's layout, but its loader (PIL) opens any format, so a PNG under a .jpg name is
    a valid input; it is shown with its real media type. ValueError for anything else (empty, truncated, unknown).
    """
    if data[:8] == PNG_SIGNATURE:
        return ("image/png", *png_size(data))
    if data[:2] == b"\xff\xd8":
        return ("image/jpeg", *jpeg_size(data))
    raise ValueError("neither a JPEG nor a PNG file" if data else "empty file (0 bytes)")


def read_display_images(cameras: Mapping[str, Camera], required: Collection[str] = ()
                        ) -> tuple[dict[str, bytes], list[str]]:
    """(camera name -> encoded bytes that `image_header` reads, one warning per camera left out); a camera in
    `required` (the model's) that cannot be read raises instead.

    Cameras without an image in the log (no data_path) are left out silently: that is how OpenScene marks a frame
    without that sensor. A file that is absent, empty, not a JPEG/PNG or truncated before its size header is left
    out with a warning that names the camera and the file.
    """
    images: dict[str, bytes] = {}
    warnings: list[str] = []
    for name, camera in cameras.items():
        if not camera.has_image:
            continue
        try:
            data = camera.load_jpeg_bytes()
            image_header(data)
        except GoalflowError as err:
            if name in required:
                raise
            warnings.append(f"camera {name} left out: {err}")
            continue
        except ValueError as err:
            reason = f"{camera.image_path} is not a readable image ({err}); restore it from the sensor blobs"
            if name in required:
                decode_jpeg_rgb(data, str(camera.image_path))  # the encoder's own error when it cannot decode it
                raise CorruptLogError(f"image of {name}: {reason}") from err
            warnings.append(f"camera {name} left out: {reason}")
            continue
        images[name] = data
    return images, warnings
