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
from goalflow_viz.recording.draw import image_header


def read_display_images(cameras: Mapping[str, Camera], required: Collection[str] = ()
                        ) -> tuple[dict[str, bytes], list[str]]:
    """(camera name -> encoded bytes that `draw.image_header` reads, one warning per camera left out); a camera in
    `required` (the model's) that cannot be read raises instead.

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
