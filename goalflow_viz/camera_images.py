"""The current frame's camera images for display: read as stored, checked by header, never decoded.

A display-only camera that is missing or unreadable degrades the scene (it is left out with a warning) instead of
failing it; the cameras the model needs are read again, and fail loudly, when the scene is encoded.
"""

from __future__ import annotations

from collections.abc import Mapping

from goalflow_core.data.types import Camera
from goalflow_core.errors import GoalflowError
from goalflow_viz.draw import image_header


def read_display_images(cameras: Mapping[str, Camera]) -> tuple[dict[str, bytes], list[str]]:
    """(camera name -> encoded bytes that `draw.image_header` reads, one warning per camera left out).

    Cameras without an image in the log (no data_path) are left out silently: that is how OpenScene marks a frame
    without that sensor. A file that is absent, empty, not a JPEG/PNG or truncated before its size header is left
    out with a warning that names the camera and the file.
    """
    images: dict[str, bytes] = {}
    warnings: list[str] = []
    for name, camera in cameras.items():
        if camera.image_path is None:
            continue
        try:
            data = camera.load_jpeg_bytes()
            image_header(data)
        except GoalflowError as err:
            warnings.append(f"camera {name} left out: {err}")
            continue
        except ValueError as err:
            warnings.append(f"camera {name} left out: {camera.image_path} is not a readable image ({err}); "
                            "restore it from the sensor blobs")
            continue
        images[name] = data
    return images, warnings
