"""Build cameras from the ``cameras:`` section through the backend registry.

Backends are looked up by name in :data:`drivers.registry.BACKENDS` (``opencv``
→ ``drivers.camera.opencv:OpenCVCamera``, ``sim`` →
``sim_backends.camera:SimCamera``), so production code never imports the
simulated camera.  Every backend class takes ``(name, source, **options)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from drivers.errors import DriverConfigError
from drivers.camera.interface import Camera
from drivers.camera.stereo import StereoPair
from drivers.camera.config import CameraDeviceConfig, CamerasSection
from drivers.registry import resolve


def make_camera(
    name: str,
    device: CameraDeviceConfig,
    *,
    image_size: tuple[int, int] | list[int] | None = None,
    source: str | None = None,
) -> Camera:
    """A (not yet opened) camera; ``source`` overrides ``device.source`` (e.g. 'auto')."""
    source = source if source is not None else device.source
    if source == "auto":
        raise DriverConfigError(f"cameras.devices.{name}.source: 'auto' needs the frame server URL of `cellctl sim serve`")
    cls = resolve("camera", device.backend)
    options = dict(
        timeout_s=device.timeout_s,
        open_timeout_s=device.open_timeout_s,
        image_size=image_size,
        bad_frame=device.bad_frame,
        black_mean_max=device.black_mean_max,
        black_peak_max=device.black_peak_max,
    )
    if device.backend == "opencv":
        options.update(loop=device.loop, exposure_s=device.exposure_s)
    return cls(name, source, **options)


def make_cameras(
    section: CamerasSection, image_sizes: Mapping[str, Sequence[int]], *, source: str | None = None
) -> tuple[Camera | None, StereoPair | None]:
    """``(model camera, hand StereoPair)`` from the section; None where not configured.

    ``image_sizes`` maps a camera name to its calibrated (width, height); a
    camera without an entry is not size-checked."""
    built = {
        name: make_camera(name, device, image_size=image_sizes.get(name),
                          source=source if device.backend == "sim" else None)
        for name, device in section.devices.items()
    }
    pair = None
    if "left" in built and "right" in built:
        pair = StereoPair(built["left"], built["right"], max_skew_s=section.pair_max_skew_s)
    elif "left" in built or "right" in built:
        raise DriverConfigError("cameras.devices: the hand cameras come as a pair; configure both left and right")
    return built.get("model"), pair
