"""One AR session logged to rerun: to an .rrd file, a spawned viewer and/or a local web viewer.

Entity layout (the 3D view is the map frame, z up; the camera is a pinhole in OpenCV axes):

- ``world/model``                     the selected model as one mesh (per-vertex colours), map frame
- ``world/camera``                    Transform3D (camera_optical in map) + Pinhole (K, image size)
- ``world/camera/image``              the camera frame (JPEG)
- ``world/camera/augmented``          the camera frame with the overlay composited (JPEG)
- ``world/camera/doors``              detected door corners (points + closed outlines), pixels
- ``pose/position/{x,y,z}``           camera position in map (m)
- ``pose/sigma_m/{name}``             1-sigma position uncertainty of an estimate (m)
- ``latency/{name}_ms``               latencies (ms), e.g. camera frame → augmented frame logged

Timelines: ``stamp`` (the message stamps, ns since the epoch) on everything, and ``frame`` (the
index of the camera frame) on the per-frame entities.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from cityar_render.errors import RenderError

ENTITY_MODEL = "world/model"
ENTITY_CAMERA = "world/camera"
ENTITY_IMAGE = "world/camera/image"
ENTITY_AUGMENTED = "world/camera/augmented"
ENTITY_DOORS = "world/camera/doors"
DOOR_COLOUR = (255, 200, 0)


def default_blueprint() -> rrb.Blueprint:
    """The viewer layout: augmented and camera frames left; model in 3D and timelines right."""
    doors = "/" + ENTITY_DOORS
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(
                    name="augmented",
                    origin="/" + ENTITY_CAMERA,
                    contents=["/" + ENTITY_AUGMENTED, doors],
                ),
                rrb.Spatial2DView(
                    name="camera", origin="/" + ENTITY_CAMERA, contents=["/" + ENTITY_IMAGE, doors]
                ),
            ),
            rrb.Vertical(
                rrb.Spatial3DView(name="model and camera (map)", origin="/world"),
                rrb.TimeSeriesView(name="pose and uncertainty", origin="/pose"),
                rrb.TimeSeriesView(name="latency", origin="/latency"),
            ),
        ),
        collapse_panels=True,
    )


class RerunLogger:
    """A rerun recording for one session; use as a context manager or call :meth:`close`.

    ``rrd_path``: write an .rrd file; ``spawn_viewer``: start a native viewer and stream to it;
    ``serve_web``: serve the web viewer on 127.0.0.1:``web_port`` (data on ``grpc_port``).
    With none of them the recording is kept in memory only (tests, dry runs).
    """

    def __init__(
        self,
        application_id: str = "cityar",
        rrd_path: str | Path | None = None,
        spawn_viewer: bool = False,
        serve_web: bool = False,
        jpeg_quality: int = 80,
        grpc_port: int = 9876,
        web_port: int = 9090,
    ) -> None:
        self.jpeg_quality = jpeg_quality
        self.rrd_path = Path(rrd_path) if rrd_path else None
        self._lock = threading.Lock()
        self._closed = False
        self._rec = rr.RecordingStream(application_id)
        sinks: list[rr.FileSink | rr.GrpcSink | rr.GrpcServerSink] = []
        try:
            if self.rrd_path is not None:
                self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
                sinks.append(rr.FileSink(str(self.rrd_path)))
            if spawn_viewer:
                self._rec.spawn(port=grpc_port, connect=False)
                sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{grpc_port}/proxy"))
            if serve_web:
                server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=grpc_port + int(spawn_viewer))
                sinks.append(server)
                rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=server.uri)
        except (OSError, RuntimeError) as err:
            raise RenderError(f"Could not open the rerun sinks ({self.rrd_path}): {err}") from None
        if sinks:
            self._rec.set_sinks(*sinks, default_blueprint=default_blueprint())
        else:
            self._memory = self._rec.memory_recording()
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def __enter__(self) -> RerunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _at(self, stamp_ns: int, frame: int | None) -> None:
        self._rec.reset_time()
        self._rec.set_time("stamp", timestamp=np.datetime64(int(stamp_ns), "ns"))
        if frame is not None:
            self._rec.set_time("frame", sequence=frame)

    def log_model(self, batches: Iterable[tuple[np.ndarray, Sequence[float]]]) -> int:
        """Log the scene as one mesh: ``batches`` of (vertices_map_m (3·T, 3) float, one
        triangle after another, diffuse RGBA in [0, 1]). Returns the triangle count."""
        positions: list[np.ndarray] = []
        colours: list[np.ndarray] = []
        for vertices_map_m, rgba in batches:
            vertices = np.asarray(vertices_map_m, np.float32).reshape(-1, 3)
            positions.append(vertices)
            rgba8 = np.clip(np.asarray(rgba, np.float64) * 255.0 + 0.5, 0, 255).astype(np.uint8)
            colours.append(np.broadcast_to(rgba8, (len(vertices), 4)))
        with self._lock:
            if not positions or sum(len(p) for p in positions) == 0:
                self._rec.log(ENTITY_MODEL, rr.Clear(recursive=False), static=True)
                return 0
            vertices = np.concatenate(positions)
            self._rec.log(
                ENTITY_MODEL,
                rr.Mesh3D(
                    vertex_positions=vertices,
                    triangle_indices=np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3),
                    vertex_colors=np.concatenate(colours),
                ),
                static=True,
            )
        return len(vertices) // 3

    def log_camera(
        self,
        stamp_ns: int,
        frame: int,
        t_map_from_cam: np.ndarray,
        k: np.ndarray,
        width: int,
        height: int,
    ) -> None:
        """The camera's pose (camera_optical in map, 4×4) and its pinhole (K in pixels)."""
        with self._lock:
            self._at(stamp_ns, frame)
            self._rec.log(
                ENTITY_CAMERA,
                rr.Transform3D(
                    translation=np.asarray(t_map_from_cam[:3, 3], np.float64),
                    mat3x3=np.asarray(t_map_from_cam[:3, :3], np.float64),
                ),
                rr.Pinhole(
                    image_from_camera=np.asarray(k, np.float64),
                    resolution=[width, height],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=1.0,
                ),
            )

    def _log_image(self, entity: str, stamp_ns: int, frame: int, image: np.ndarray | bytes) -> None:
        if isinstance(image, bytes | bytearray | memoryview):
            jpeg = bytes(image)
        else:
            # OpenCV's libjpeg-turbo encodes ~1.5x faster than rerun's own compress().
            ok, encoded = cv2.imencode(
                ".jpg",
                cv2.cvtColor(np.asarray(image, np.uint8), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality],
            )
            if not ok:
                raise RenderError(f"could not JPEG-encode a {image.shape} frame for {entity}")
            jpeg = encoded.tobytes()
        archetype = rr.EncodedImage(contents=jpeg, media_type="image/jpeg")
        with self._lock:
            self._at(stamp_ns, frame)
            self._rec.log(entity, archetype)

    def log_camera_image(self, stamp_ns: int, frame: int, image: np.ndarray | bytes) -> None:
        """The camera frame: RGB uint8 (H, W, 3), or JPEG bytes logged as they are."""
        self._log_image(ENTITY_IMAGE, stamp_ns, frame, image)

    def log_augmented_image(self, stamp_ns: int, frame: int, image_rgb: np.ndarray) -> None:
        """The camera frame with the overlay composited, RGB uint8 (H, W, 3)."""
        self._log_image(ENTITY_AUGMENTED, stamp_ns, frame, image_rgb)

    def log_doors(
        self, stamp_ns: int, frame: int | None, corners_px: Sequence[np.ndarray], labels: list[str]
    ) -> None:
        """Detected doors: per door a (4, 2) array of image corners (px, TL TR BR BL)."""
        with self._lock:
            self._at(stamp_ns, frame)
            if not corners_px:
                self._rec.log(ENTITY_DOORS, rr.Clear(recursive=False))
                return
            quads = [np.asarray(c, np.float32).reshape(4, 2) for c in corners_px]
            self._rec.log(
                ENTITY_DOORS,
                rr.Points2D(np.concatenate(quads), colors=DOOR_COLOUR, radii=3.0),
                rr.LineStrips2D(
                    [np.vstack([q, q[:1]]) for q in quads], colors=DOOR_COLOUR, labels=labels
                ),
            )

    def log_pose(self, stamp_ns: int, position_map_m: np.ndarray) -> None:
        """Camera position in map (m) on ``pose/position/{x,y,z}``."""
        with self._lock:
            self._at(stamp_ns, None)
            for axis, value in zip("xyz", np.asarray(position_map_m, np.float64), strict=True):
                self._rec.log(f"pose/position/{axis}", rr.Scalars(float(value)))

    def log_sigma(self, stamp_ns: int, name: str, sigma_m: float) -> None:
        """A 1-sigma position uncertainty (m) of one estimate on ``pose/sigma_m/<name>``."""
        with self._lock:
            self._at(stamp_ns, None)
            self._rec.log(f"pose/sigma_m/{name}", rr.Scalars(float(sigma_m)))

    def log_latency(self, stamp_ns: int, name: str, latency_ms: float) -> None:
        """One latency sample (ms) on ``latency/<name>_ms``."""
        with self._lock:
            self._at(stamp_ns, None)
            self._rec.log(f"latency/{name}_ms", rr.Scalars(float(latency_ms)))

    def flush(self) -> None:
        with self._lock:
            if not self._closed:
                self._rec.flush()

    def close(self) -> None:
        """Flush and close every sink; the .rrd file is complete afterwards. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._rec.flush()
            self._rec.disconnect()


def rrd_row_counts(rrd_path: str | Path) -> dict[str, int]:
    """Rows logged per entity path (``/world/camera/augmented`` …) in an .rrd file: how tests
    and reports count the frames a session logged."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    try:
        chunks = list(RrdReader(str(rrd_path)).stream())
    except (OSError, ValueError, RuntimeError) as err:
        raise RenderError(f"Could not read the rerun recording {rrd_path}: {err}") from None
    for chunk in chunks:
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


def rrd_scalars(rrd_path: str | Path, entity_path: str) -> tuple[np.ndarray, np.ndarray]:
    """(stamps_ns int64, values float64) of a scalar timeline, e.g. ``/latency/augment_ms``,
    in stamp order: how reports read latencies and uncertainties back."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    stamps: list[np.ndarray] = []
    values: list[np.ndarray] = []
    try:
        chunks = list(RrdReader(str(rrd_path)).stream())
    except (OSError, ValueError, RuntimeError) as err:
        raise RenderError(f"Could not read the rerun recording {rrd_path}: {err}") from None
    for chunk in chunks:
        if chunk.entity_path != entity_path:
            continue
        batch = chunk.to_record_batch()
        stamps.append(batch.column("stamp").cast(pa.int64()).to_numpy())
        values.append(np.array([v[0] for v in batch.column("Scalars:scalars").to_pylist()]))
    if not stamps:
        return np.zeros(0, np.int64), np.zeros(0)
    t, v = np.concatenate(stamps), np.concatenate(values)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]
