"""Frame-to-frame marker tracking: search near where markers were, scan the whole frame now and then.

Robots move a few pixels between frames, so looking only around each marker's last position cuts
the detector's work to a few percent of the image. A marker seen last frame and missing now
triggers a full-frame scan at once; a periodic full scan picks up robots entering the view. A
marker the detector misses for a frame or two (flicker, a hand) keeps its search window for
`full_every` frames, so it is found again as soon as it is readable.
"""

from __future__ import annotations

import cv2
import numpy as np

from maru_fleet.camera.detector import MarkerDetector, detect_corners

_GAP_PX = 8  # grey border between windows in the mosaic


class RegionTracker:
    """`detect(frame)` like `detect_corners`, cheaper on a video where markers move little."""

    def __init__(self, detector: MarkerDetector, full_every: int = 15, margin: float = 1.0) -> None:
        """`full_every`: scan the whole frame on every n-th frame (1: always); `margin`: search room."""
        if full_every < 1 or margin <= 0:
            raise ValueError("region tracking needs full_every >= 1 and a positive margin")
        self.detector = detector
        self.full_every = full_every
        self.margin = margin  # in marker sides around where the marker was
        self._last: dict[int, tuple[np.ndarray, int]] = {}  # id -> (corners, frame last seen)
        self._frame = -1
        self._last_full = -full_every
        self.full_scans = 0

    def reset(self) -> None:
        """Forget every marker (the video jumped): the next frame is scanned whole."""
        self._last.clear()
        self._last_full = self._frame - self.full_every

    def detect(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Marker ids (M,) and pixel corners (M, 4, 2) seen in this frame, sorted by id."""
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        self._frame += 1
        self._last = {i: seen for i, seen in self._last.items() if self._frame - seen[1] <= self.full_every}
        if not self._last or self._frame - self._last_full >= self.full_every:
            return self._full(gray)
        found = self._search_windows(gray)
        just_seen = {i for i, (_, when) in self._last.items() if when == self._frame - 1}
        if not just_seen <= set(found):
            return self._full(gray)  # lost since last frame (moved fast, occluded): look everywhere
        return self._keep(found)

    def _full(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ids, corners = detect_corners(gray, self.detector)
        self.full_scans += 1
        self._last_full = self._frame
        return self._keep(dict(zip(ids.tolist(), corners)))

    def _keep(self, found: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        for marker_id, corners in found.items():
            self._last[marker_id] = (corners, self._frame)
        order = sorted(found)
        return np.array(order, dtype=np.int64), np.array([found[i] for i in order]).reshape(-1, 4, 2)

    def _search_windows(self, gray: np.ndarray) -> dict[int, np.ndarray]:
        """Detect in all search windows at once: laid side by side in one small mosaic image."""
        height, width = gray.shape
        windows = []
        for corners, _ in self._last.values():
            room = float(np.linalg.norm(corners[1] - corners[0])) * self.margin + 4.0
            x0, y0 = np.maximum(np.floor(corners.min(axis=0) - room).astype(int), 0)
            x1, y1 = np.minimum(np.ceil(corners.max(axis=0) + room).astype(int), [width, height])
            windows.append((x0, y0, x1, y1))
        total = sum(x1 - x0 for x0, _, x1, _ in windows) + _GAP_PX * (len(windows) + 1)
        tallest = max(y1 - y0 for _, y0, _, y1 in windows) + 2 * _GAP_PX
        mosaic = np.full((tallest, total), 128, dtype=gray.dtype)
        starts, shifts = [], []
        x = _GAP_PX
        for x0, y0, x1, y1 in windows:
            mosaic[_GAP_PX : _GAP_PX + y1 - y0, x : x + x1 - x0] = gray[y0:y1, x0:x1]
            starts.append(x - _GAP_PX / 2)
            shifts.append((x0 - x, y0 - _GAP_PX))
            x += x1 - x0 + _GAP_PX
        ids, corners = detect_corners(mosaic, self.detector)
        found: dict[int, np.ndarray] = {}
        for marker_id, box in zip(ids.tolist(), corners):
            window = int(np.searchsorted(starts, box[:, 0].mean(), side="right")) - 1
            found.setdefault(marker_id, box + shifts[window])
        return found
