"""The cell's RGB cameras (R1: I_ext, I_wrist; R32: a D435i outside, a D405 on the wrist),
each a source of ``latest() -> (image, stamp)``: an RGB array of the station's size and the
``time.perf_counter()`` at which it arrived (issue 12, item 2).

- ``RealSenseCamera``: pyrealsense2, one device by serial number, colour stream at the
  camera's native size, resized to the station's (the priors were trained at 128 x 128);
- ``RecordedCamera``: frames from an ``.npz`` (``frames``: n x h x w x 3 uint8, ``times``:
  seconds from the start), replayed in wall-clock time (rehearsal without a camera);
- ``LoopbackCamera``: the loopback cell's renders of its SimStation (``loopback_link``).

A frame older than the station's limit is *stale*: the station holds the decision and
stops after a second of it (issue 12, item 5).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from forcerft_drake.errors import ForceRFTError


def resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    if image.shape[:2] == (height, width):
        return image
    from PIL import Image

    return np.asarray(Image.fromarray(image).resize((width, height), Image.BILINEAR))


class RealSenseCamera:
    def __init__(self, serial: str, width: int, height: int, fps: int = 30,
                 stream_size: tuple[int, int] = (640, 480)):
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self.stream_size = stream_size
        self._pipeline = None
        self._latest = (np.zeros((height, width, 3), np.uint8), -np.inf)
        self._lock = threading.Lock()
        self._running = False
        self._thread = None

    def connect(self) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise ForceRFTError("the cameras need pyrealsense2: pip install "
                                "'forcerft_drake[hardware]'") from None
        if not self.serial:
            raise ForceRFTError("a RealSense camera needs its serial number in the scenario "
                                "(station.hardware.camera_*_serial)")
        pipeline, config = rs.pipeline(), rs.config()
        config.enable_device(self.serial)
        config.enable_stream(rs.stream.color, *self.stream_size, rs.format.rgb8, self.fps)
        try:
            pipeline.start(config)
            pipeline.wait_for_frames(2000)
        except RuntimeError as error:
            raise ForceRFTError(f"RealSense {self.serial}: {error}") from None
        self._pipeline = pipeline
        self._running = True
        self._thread = threading.Thread(target=self._read, name=f"realsense-{self.serial}",
                                        daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while self._running:
            try:
                frames = self._pipeline.wait_for_frames(500)
            except RuntimeError:
                continue  # no frame in time: the station sees the frame age
            color = frames.get_color_frame()
            if not color:
                continue
            stamp = time.perf_counter()
            image = resize(np.asanyarray(color.get_data()), self.width, self.height)
            with self._lock:
                self._latest = (image, stamp)

    def latest(self) -> tuple[np.ndarray, float]:
        with self._lock:
            return self._latest

    def stamp(self) -> float:
        with self._lock:
            return self._latest[1]

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None


class RecordedCamera:
    """Replays recorded frames in wall-clock time from ``connect``; after the last frame
    the last one stays (and grows stale, as a camera that stopped would)."""

    def __init__(self, path: str | Path, width: int, height: int):
        self.path, self.width, self.height = Path(path), width, height
        self._start = None

    def connect(self) -> None:
        try:
            data = np.load(self.path)
            self._frames, self._times = data["frames"], np.asarray(data["times"], float)
        except (OSError, KeyError, ValueError) as error:
            raise ForceRFTError(f"{self.path}: not a camera recording ({error})") from None
        if self._frames.ndim != 4 or len(self._frames) != len(self._times):
            raise ForceRFTError(f"{self.path}: frames must be n x h x w x 3 with n times")
        self._start = time.perf_counter()

    def latest(self) -> tuple[np.ndarray, float]:
        elapsed = time.perf_counter() - self._start
        index = max(0, int(np.searchsorted(self._times, elapsed, side="right")) - 1)
        return (resize(self._frames[index], self.width, self.height),
                self._start + self._times[index])

    def stamp(self) -> float:
        elapsed = time.perf_counter() - self._start
        index = max(0, int(np.searchsorted(self._times, elapsed, side="right")) - 1)
        return self._start + self._times[index]

    def close(self) -> None:
        return None


class LoopbackCamera:
    def __init__(self, link, index: int):
        self._link, self._index = link, index

    def connect(self) -> None:
        return None

    def latest(self) -> tuple[np.ndarray, float]:
        return self._link.read_image(self._index)

    def stamp(self) -> float:
        self._link.camera_wanted.value = time.perf_counter()  # a camera streams anyway
        return self._link.image_stamps[self._index]

    def close(self) -> None:
        return None
