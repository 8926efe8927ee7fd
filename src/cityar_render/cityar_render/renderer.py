"""Offscreen renderer core: a scene of material batches → colour, object ids and depth.

moderngl on EGL (llvmpipe on a CPU machine, the vendor driver on a GPU one); no window, no rclpy.

Frames and units
    Vertices are in the local ``map`` frame (metres, float32 — the per-database origin is already
    subtracted). The pose is ``t_cam_from_map`` (4×4, float64 accepted), mapping a ``map`` point
    into ``camera_optical`` (OpenCV: x right, y down, z forward). Pixels: u right, v down, the
    centre of the top-left pixel is (0, 0); image rows come back top-down.

Camera
    :class:`CameraModel` holds the OpenCV intrinsics ``k`` (3×3), the image size and optional
    plumb_bob distortion ``(k1, k2, p1, p2, k3)``. The projection matrix is the exact one of
    docs/PLATFORM.md (pixel-centre +0.5, no y flip; it reverses the winding: front faces are clockwise
    on screen). With distortion, the scene is rendered undistorted at a larger size that covers
    every output ray and warped with a map precomputed once from ``cv2.undistortPoints`` (tight
    criteria), so a rendered point lands where ``cv2.projectPoints`` with the same distortion
    puts it.

Scene
    :class:`Batch` is one material: a triangle soup (``positions_map_m`` N×3 with N = 3·T), one
    object id per triangle (int ≥ 0), an RGBA base colour in [0, 1] and optionally an RGB texture
    (uint8 H×W×3, repeated) with per-vertex ``uv``. :meth:`Renderer.upload` puts a list of batches
    on the GPU once (one vertex buffer and its index buffers, one draw call per batch; vertices
    shared by triangles of one plane and object are stored once); :meth:`Renderer.render` draws
    it from any pose.

Culling
    Triangles that bound a closed solid (:mod:`cityar_render.closed_surfaces`: found from the
    topology across all batches, turned to face out) are drawn with back-face culling, open
    surfaces from both sides (a reversed copy of each triangle); the back faces are dropped on
    the CPU before the draw (one plane test per triangle), so llvmpipe's single draw thread does
    not shade their vertices either. The ids and the picture are those without culling (depth
    within two 24-bit steps; where coincident surfaces of two objects tie, either may win, as
    the draw order decides). Exception, the near plane: a batch with a closed surface whose
    bounding box the near plane may reach (the camera inside or at a building) is drawn as
    uploaded, unculled. The overlay bench's 50k-triangle scenes at 1280×720 (load 3.4–3.8):
    street canyon 52 → 29 ms CPU per rendering, scattered boxes 137 → 52 ms. Real models are
    closed in part only (an NRW LoD2 tile: 39 % of the triangles; T-junctions and walls shared
    by neighbours leave the rest open). Upload finds the surfaces once (~80 ms per 50k
    triangles).

Lighting
    :class:`Lighting`: a directional light given as the unit vector from the surface toward the
    light in ``map`` (``to_light_map``), plus ambient; both sides of a surface are lit as the side
    facing the camera (model polygons have no reliable orientation). Computed per triangle (flat),
    which for planar triangles equals per-pixel lighting.

Contexts
    Each :class:`Renderer` owns one standalone GL context and makes it current for every call,
    so several renderers (the simulator's, the overlay's) can live in one process; a
    :class:`Scene` belongs to the renderer that uploaded it.

Output (:class:`Frame`)
    ``colour_rgba`` (H×W×4 uint8), ``ids`` (H×W int32: the triangle's object id + 1, 0 =
    background), ``depth_m`` (H×W float32: camera-frame z in metres, +inf = background; from the
    24-bit depth buffer, see :func:`depth_from_window` for its resolution).

Example::

    camera = CameraModel(k=k, width=640, height=480, dist=dist)
    with Renderer(camera) as renderer:
        scene = renderer.upload([Batch(positions_map_m=p, object_ids=ids)])
        frame = renderer.render(scene, t_cam_from_map, Lighting(to_light_map=(0.3, 0.2, 0.9)))
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from functools import cached_property
from types import TracebackType

import cv2
import moderngl
import numpy as np

from cityar_render.closed_surfaces import ClosedSurfaces, closed_surfaces, near_eye
from cityar_render.errors import RenderError
from cityar_ros.camera_model import CameraModel

# Lighting is computed once per vertex and passed flat: a triangle is planar, so its normal and
# the side facing the eye (the sign of dot(n, eye - p), equal at every point of the plane) are the
# same at all its vertices; per-fragment lighting cost llvmpipe ~20 % of the frame for nothing.
_VERTEX_SHADER = """
#version 330
uniform mat4 u_proj;
uniform mat4 u_cam_from_map;
uniform vec3 u_to_light_map;
uniform vec3 u_eye_map;
uniform float u_ambient;
uniform float u_diffuse;
in vec3 in_position;
in vec3 in_normal;
in int in_id;
#ifdef TEXTURED
in vec2 in_uv;
out vec2 v_uv;
#endif
flat out float v_shade;
flat out int v_id;
void main() {
    vec3 n = in_normal;
    if (dot(n, u_eye_map - in_position) < 0.0) n = -n;
    v_shade = u_ambient + u_diffuse * max(dot(n, u_to_light_map), 0.0);
    v_id = in_id + 1;
#ifdef TEXTURED
    v_uv = in_uv;
#endif
    gl_Position = u_proj * (u_cam_from_map * vec4(in_position, 1.0));
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform vec4 u_colour;
#ifdef TEXTURED
uniform sampler2D u_texture;
in vec2 v_uv;
#endif
flat in float v_shade;
flat in int v_id;
layout(location = 0) out vec4 f_colour;
layout(location = 1) out int f_id;
void main() {
    vec4 base = u_colour;
#ifdef TEXTURED
    base *= texture(u_texture, v_uv);
#endif
    f_colour = vec4(base.rgb * v_shade, base.a);
    f_id = v_id;
}
"""


def _shader(source: str, textured: bool) -> str:
    """``source`` with TEXTURED defined or not (the define goes after the #version line)."""
    version, body = source.lstrip().split("\n", 1)
    return f"{version}\n{'#define TEXTURED' if textured else ''}\n{body}"


# glibc mallopt parameters (malloc.h) and the values keep_freed_frames sets.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_BYTES = 32 * 2**20
_TRIM_THRESHOLD_BYTES = 128 * 2**20


def keep_freed_frames() -> None:
    """Make glibc keep freed frame-sized blocks in the heap (process-wide; elsewhere a no-op).

    Rendering and compositing allocate and free several arrays of megabytes per frame. glibc
    returns such blocks to the kernel on free (mmap threshold, heap trimming) and the next frame
    page-faults them back in: 1.5–2.5 ms per 720p buffer in this project's VM.
    Up to 128 MiB of freed memory then stays with the process instead.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return
    mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_BYTES)
    mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES)


# The depth buffer read as GL_UNSIGNED_INT: window depth 1 (the far plane, the clear value).
_DEPTH_ONE = 2**32 - 1

# Undistortion iterations: OpenCV's default 5 leave ~0.2 px at the image corners (docs/PLATFORM.md).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


def projection_matrix(
    k: np.ndarray, width: int, height: int, near_m: float, far_m: float
) -> np.ndarray:
    """OpenGL clip matrix applied to ``camera_optical`` points; rows then read top-down.

    The +0.5 moves OpenCV's pixel centres (integers) onto GL's (half-integers).
    """
    fx, fy, cx, cy, skew = k[0, 0], k[1, 1], k[0, 2], k[1, 2], k[0, 1]
    n, f = near_m, far_m
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * fx / width
    p[0, 1] = 2.0 * skew / width
    p[0, 2] = 2.0 * (cx + 0.5) / width - 1.0
    p[1, 1] = 2.0 * fy / height
    p[1, 2] = 2.0 * (cy + 0.5) / height - 1.0
    p[2, 2] = (f + n) / (f - n)
    p[2, 3] = -2.0 * f * n / (f - n)
    p[3, 2] = 1.0
    return p


@dataclass
class Batch:
    """One material's triangles (see the module docstring for frames and units)."""

    positions_map_m: np.ndarray
    object_ids: np.ndarray
    colour_rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    uv: np.ndarray | None = None
    texture_rgb: np.ndarray | None = None
    name: str = ""
    # Names the texture (its image file): batches with one key share one GL texture, kept by
    # the renderer across uploads. "": the batch's own, freed with its scene.
    texture_key: str = ""

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions_map_m, dtype=np.float32).reshape(-1, 3)
        if pos.shape[0] % 3:
            raise RenderError(f"batch {self.name!r}: vertex count {pos.shape[0]} is not 3·T")
        n_tri = pos.shape[0] // 3
        ids = np.asarray(self.object_ids, dtype=np.int32).ravel()
        if ids.size != n_tri:
            raise RenderError(f"batch {self.name!r}: {ids.size} object ids for {n_tri} triangles")
        self.positions_map_m = pos
        self.object_ids = ids
        if (self.uv is None) != (self.texture_rgb is None):
            raise RenderError(f"batch {self.name!r}: a texture needs uv and uv needs a texture")
        if self.uv is not None:
            self.uv = np.asarray(self.uv, dtype=np.float32).reshape(-1, 2)
            if self.uv.shape[0] != pos.shape[0]:
                raise RenderError(f"batch {self.name!r}: uv count differs from vertex count")
            tex = np.asarray(self.texture_rgb)
            if tex.dtype != np.uint8 or tex.ndim != 3 or tex.shape[2] != 3:
                raise RenderError(f"batch {self.name!r}: texture must be uint8 HxWx3")
            self.texture_rgb = np.ascontiguousarray(tex)

    @property
    def triangle_count(self) -> int:
        """Number of triangles."""
        return self.object_ids.size


def triangle_normals(positions_map_m: np.ndarray) -> np.ndarray:
    """Unit normal of each triangle of an N×3 soup, repeated per vertex (N×3 float32).

    Rounded to 2⁻¹⁶ so that the triangles of one plane get the same normal and share vertices
    (:func:`welded`); that moves the shading by at most 0.002 of a grey level.
    """
    tri = np.asarray(positions_map_m, dtype=np.float64).reshape(-1, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 0, n / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
    n = np.round(n * 2.0**16) / 2.0**16
    return np.repeat(n, 3, axis=0).astype(np.float32)


def welded(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct records of a structured vertex array in order of first use, and for each
    input record its index into them (uint32).

    A triangle soup drawn through these indices shades each shared vertex once (llvmpipe's
    vertex stage runs on one thread: ~40 % of it for a tessellated facade).
    """
    records = np.ascontiguousarray(vertices)
    key = records.view(np.dtype((np.void, records.dtype.itemsize))).ravel()
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return records[first[order]], rank[inverse.ravel()].astype(np.uint32)


def facing_out(triangles: np.ndarray, closed: np.ndarray, flip: np.ndarray) -> np.ndarray:
    """T×3 vertex indices → the index list for drawing with back-face culling: closed triangles
    once, facing out (``flip``: second and third vertex swapped), open ones twice, as given and
    reversed (uint32, in the given order)."""
    oriented = np.where(flip[:, None], triangles[:, [0, 2, 1]], triangles)
    out = np.repeat(oriented, np.where(closed, 1, 2), axis=0)
    second = np.cumsum(np.where(closed, 1, 2))[~closed] - 1
    out[second] = out[second][:, [0, 2, 1]]
    return out.astype(np.uint32).ravel()


def triangle_planes(triangles: np.ndarray) -> np.ndarray:
    """T×3×3 corners → T×4 planes (unit normal of the winding, n·corner; 0 for a degenerate
    triangle), float64."""
    p = np.asarray(triangles, dtype=np.float64)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return np.c_[n, np.einsum("ij,ij->i", n, p[:, 0])]


def near_reach(k: np.ndarray, width: int, height: int, near_m: float) -> float:
    """Largest distance (m) from the eye to a point of the near plane inside the image of
    intrinsics ``k`` (px): no point closer than ``near_m`` along z is seen farther away."""
    fx, fy, cx, cy, skew = k[0, 0], k[1, 1], k[0, 2], k[1, 2], k[0, 1]
    y = max(cy + 0.5, height - 0.5 - cy) / fy
    x = (max(cx + 0.5, width - 0.5 - cx) + abs(skew) * y) / fx
    return near_m * float(np.sqrt(1.0 + x * x + y * y))


@dataclass(frozen=True)
class Lighting:
    """Directional light toward ``to_light_map`` (unit vector in ``map``) plus ambient."""

    to_light_map: tuple[float, float, float] = (0.3, -0.4, 0.87)
    ambient: float = 0.45
    diffuse: float = 0.55


class Frame:
    """One rendering: ``colour_rgba`` uint8, ``ids`` int32 (id + 1, 0 = none), ``depth_m``.

    ``window_depth`` is the depth buffer as read back (uint32, 0 … 2³²−1 for the window depth
    d in [0, 1]); ``depth_m`` is computed from it on first use (the shaded overlay needs none),
    see :func:`depth_from_window`.
    """

    def __init__(
        self,
        colour_rgba: np.ndarray,
        ids: np.ndarray,
        window_depth: np.ndarray,
        near_m: float,
        far_m: float,
    ) -> None:
        self.colour_rgba = colour_rgba
        self.ids = ids
        self.window_depth = window_depth
        self.near_m = near_m
        self.far_m = far_m

    @cached_property
    def depth_m(self) -> np.ndarray:
        """Camera z (m, H×W float32, +inf = background)."""
        return depth_from_window(self.window_depth, self.ids, self.near_m, self.far_m)


# A triangle is kept for the GPU's back-face culling unless the eye is this far (m) behind its
# plane: nearly edge-on ones are left to the GPU, which sees them in float32.
_BEHIND_TOLERANCE_M = 1e-6


@dataclass
class _CulledTriangles:
    """A batch's triangles for drawing with back-face culling (see :func:`facing_out`): their
    vertex indices (T×3 uint32), planes (T×4: unit normal n and n·p, m, in ``map``), and the
    index buffer their front faces are written to per frame (:meth:`write_front`)."""

    vao: moderngl.VertexArray
    ibo: moderngl.Buffer
    index: np.ndarray
    plane: np.ndarray

    def write_front(self, eye_map: np.ndarray) -> int:
        """Write the triangles the eye sees from the front into the index buffer; returns the
        number of indices. The GPU would cull the others after shading their vertices: on
        llvmpipe that is its draw thread's time, serial with the rasterizer's."""
        front = self.index[self.plane[:, :3] @ eye_map - self.plane[:, 3] > -_BEHIND_TOLERANCE_M]
        self.ibo.write(front)
        return front.size


@dataclass
class _GpuBatch:
    """``vao`` draws the triangles as given; ``culled`` (None without closed surfaces or
    culling) closed ones facing out and open ones twice, for drawing with back-face culling;
    ``surfaces``: the indices of the closed surfaces among its triangles."""

    vao: moderngl.VertexArray
    culled: _CulledTriangles | None
    buffers: tuple[moderngl.Buffer, ...]
    texture: moderngl.Texture | None
    colour_rgba: tuple[float, float, float, float]
    surfaces: np.ndarray
    owns_texture: bool = True


@dataclass
class Scene:
    """Batches on the GPU; made by :meth:`Renderer.upload`, freed by :meth:`release`."""

    batches: list[_GpuBatch] = field(default_factory=list)
    ctx: moderngl.Context | None = None
    closed: ClosedSurfaces | None = None

    @property
    def draw_calls(self) -> int:
        """Draw calls per rendered frame (one per batch)."""
        return len(self.batches)

    def release(self) -> None:
        """Free the GPU buffers."""
        if self.ctx is None or not self.batches:
            return
        with self.ctx:
            for b in self.batches:
                b.vao.release()
                if b.culled is not None:
                    b.culled.vao.release()
                for buffer in b.buffers:
                    buffer.release()
                if b.texture is not None and b.owns_texture:
                    b.texture.release()
        self.batches.clear()


@dataclass(frozen=True)
class _Warp:
    """Where each output (distorted) pixel samples the undistorted render: float coordinates
    (``map_x``, ``map_y``) and the nearest pixel (``nearest``, CV_16SC2 for ``cv2.remap``)."""

    map_x: np.ndarray
    map_y: np.ndarray
    nearest: np.ndarray


def depth_from_window(
    window_depth: np.ndarray, ids: np.ndarray, near_m: float, far_m: float
) -> np.ndarray:
    """Camera z (m, float32, +inf where ``ids`` is 0) from the depth buffer read as uint32.

    With the projection of :func:`projection_matrix`, 1/z = 1/far + (1/near − 1/far)·(1 − d) for
    the window depth d: affine in d, and 1 − d = (2³²−1 − value)/(2³²−1) is exact where distant
    points crowd near d = 1. The 24-bit buffer's step in z is z²·(1/near − 1/far)·2⁻²⁴ (near
    0.05 m: 0.1 mm at 10 m, 1.2 cm at 100 m); rendered depths are within two steps (tested).
    """
    one_minus_d = np.subtract(np.uint32(_DEPTH_ONE), window_depth, dtype=np.uint32)
    scale = (1.0 / near_m - 1.0 / far_m) / _DEPTH_ONE
    inv_z = np.multiply(one_minus_d, np.float32(scale), dtype=np.float32)
    inv_z += np.float32(1.0 / far_m)
    depth = np.reciprocal(inv_z, out=inv_z)
    np.copyto(depth, np.float32(np.inf), where=ids == 0)
    return depth


class Renderer:
    """Offscreen renderer for one camera (see the module docstring).

    ``supersample`` ≥ 1 scales the internal undistorted render's focal length (anti-aliasing and
    sharper warping at a cost in speed). The default is 1 without distortion (the scene is then
    rendered directly at the output size, pixel-exact) and 2 with distortion: the warp samples the
    internal render at the nearest pixel, so its grid must be finer than the output's to keep
    edges and corners within 0.5 px of ``cv2.projectPoints`` (at 1 they drift up to ~0.8 px).
    ``anisotropy`` is the textures' anisotropic filtering (1 = off; llvmpipe pays ~2× per frame
    for 8).
    """

    def __init__(
        self, camera: CameraModel, supersample: float | None = None, anisotropy: float = 1.0
    ) -> None:
        if supersample is None:
            supersample = 2.0 if camera.distorted else 1.0
        if supersample < 1.0:
            raise RenderError(f"supersample must be >= 1, got {supersample}")
        self.camera = camera
        self._anisotropy = float(anisotropy)
        # GL textures by Batch.texture_key: one upload (and mipmap build) per image.
        self._textures: dict[str, moderngl.Texture] = {}
        keep_freed_frames()
        try:
            self._ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as err:  # moderngl raises plain Exception when EGL is missing
            raise RenderError(
                f"could not create an EGL OpenGL context ({err}); install libegl1 libgl1 "
                "libegl-mesa0 libgl1-mesa-dri"
            ) from None
        with self._ctx:
            # One program per material kind: the untextured one interpolates nothing.
            self._programs = {
                textured: self._ctx.program(
                    vertex_shader=_shader(_VERTEX_SHADER, textured),
                    fragment_shader=_shader(_FRAGMENT_SHADER, textured),
                )
                for textured in (False, True)
            }
            self._internal_k, self._internal_size, self._warp = self._plan(camera, supersample)
            w, h = self._internal_size
            self._colour_rb = self._ctx.renderbuffer((w, h), components=4)
            self._id_rb = self._ctx.renderbuffer((w, h), components=1, dtype="i4")
            self._depth_rb = self._ctx.depth_renderbuffer((w, h))
            self._fbo = self._ctx.framebuffer([self._colour_rb, self._id_rb], self._depth_rb)
            # Cleared apart under a background colour: Framebuffer.clear writes one value into
            # every attachment, and the id buffer must start at 0.
            self._fbo_colour = self._ctx.framebuffer([self._colour_rb], self._depth_rb)
            self._fbo_ids = self._ctx.framebuffer([self._id_rb])
            proj = projection_matrix(self._internal_k, w, h, camera.near_m, camera.far_m)
            self._near_reach_m = near_reach(self._internal_k, w, h, camera.near_m)
            for program in self._programs.values():
                program["u_proj"].write(proj.T.astype(np.float32).tobytes())
            # Read-back buffers of the undistorted render, reused when a warp follows.
            self._colour_buf = np.empty((h, w, 4), np.uint8)
            self._ids_buf = np.empty((h, w), np.int32)
            self._window_depth_buf = np.empty((h, w), np.uint32)

    @property
    def internal_size(self) -> tuple[int, int]:
        """(width, height) of the undistorted render before the distortion warp (px)."""
        return self._internal_size

    @property
    def gl_renderer(self) -> str:
        """The OpenGL renderer string (e.g. ``llvmpipe``)."""
        # Only the current context answers glGetString: make ours current for the query.
        with self._ctx:
            return str(self._ctx.info["GL_RENDERER"])

    @staticmethod
    def _plan(
        camera: CameraModel, supersample: float
    ) -> tuple[np.ndarray, tuple[int, int], _Warp | None]:
        w, h = camera.width, camera.height
        if not camera.distorted and supersample == 1.0:
            return camera.k, (w, h), None
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        if camera.distorted:
            norm = cv2.undistortPoints(
                pix, camera.k, camera.dist, criteria=_UNDISTORT_CRITERIA
            ).reshape(-1, 2)
        else:
            k_inv = np.linalg.inv(camera.k)
            norm = (np.c_[pix.reshape(-1, 2), np.ones(w * h)] @ k_inv.T)[:, :2]
        fx, fy = camera.k[0, 0] * supersample, camera.k[1, 1] * supersample
        margin_px = 2.0
        lo, hi = norm.min(axis=0), norm.max(axis=0)
        cx = -lo[0] * fx + margin_px
        cy = -lo[1] * fy + margin_px
        wi = int(np.ceil((hi[0] - lo[0]) * fx + 2 * margin_px)) + 1
        hi_ = int(np.ceil((hi[1] - lo[1]) * fy + 2 * margin_px)) + 1
        k_int = np.array([[fx, camera.k[0, 1] * supersample, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        # Skew: u = fx·x + s·y + cx, so the internal pixel of a normalised ray is k_int @ (x, y, 1).
        uv_int = np.c_[norm, np.ones(norm.shape[0])] @ k_int.T
        map_x = uv_int[:, 0].reshape(h, w).astype(np.float32)
        map_y = uv_int[:, 1].reshape(h, w).astype(np.float32)
        # The margin keeps every ray inside the render: no nearest pixel falls off its border.
        nearest = np.rint(uv_int[:, :2]).reshape(h, w, 2).astype(np.int16)
        return k_int, (wi, hi_), _Warp(map_x, map_y, nearest)

    def upload(self, batches: list[Batch], cull_closed: bool = True) -> Scene:
        """Put the batches on the GPU once; returns the scene to render. ``cull_closed``: draw
        closed surfaces with back-face culling (the same picture, see the module docstring)."""
        with self._ctx:
            return self._upload([b for b in batches if b.triangle_count], cull_closed)

    def _upload(self, batches: list[Batch], cull_closed: bool) -> Scene:
        closed = None
        if cull_closed and batches:
            closed = closed_surfaces(np.concatenate([b.positions_map_m for b in batches]))
        scene = Scene(ctx=self._ctx, closed=closed if closed is not None and closed.count else None)
        first = 0
        for batch in batches:
            triangles = slice(first, first + batch.triangle_count)
            first = triangles.stop
            scene.batches.append(self._upload_batch(batch, scene.closed, triangles))
        return scene

    def _upload_batch(
        self, batch: Batch, closed: ClosedSurfaces | None, triangles: slice
    ) -> _GpuBatch:
        """One batch on the GPU; ``triangles``: its triangles' place in ``closed``."""
        textured = batch.texture_rgb is not None
        fields = [("p", "f4", 3), ("n", "f4", 3), ("id", "i4")]
        data = np.empty(batch.positions_map_m.shape[0], dtype=fields + [("uv", "f4", 2)] * textured)
        data["p"] = batch.positions_map_m
        data["n"] = triangle_normals(batch.positions_map_m)
        data["id"] = np.repeat(batch.object_ids, 3)
        if textured:
            data["uv"] = batch.uv
        vertices, index = welded(data)
        vbo = self._ctx.buffer(vertices.tobytes())
        layout = "3f 3f 1i 2f" if textured else "3f 3f 1i"
        names = ["in_position", "in_normal", "in_id"] + ["in_uv"] * textured
        buffers = [vbo]

        def vertex_array(
            triangle_index: np.ndarray,
        ) -> tuple[moderngl.VertexArray, moderngl.Buffer]:
            ibo = self._ctx.buffer(triangle_index.tobytes())
            buffers.append(ibo)
            vao = self._ctx.vertex_array(
                self._programs[textured], [(vbo, layout, *names)], ibo, index_element_size=4
            )
            return vao, ibo

        vao, _ = vertex_array(index)
        culled, surfaces = None, np.zeros(0, np.int64)
        if closed is not None:
            surface = closed.surface[triangles]
            surfaces = np.unique(surface[surface >= 0])
            if surfaces.size:
                out = facing_out(index.reshape(-1, 3), surface >= 0, closed.flip[triangles])
                out = out.reshape(-1, 3)
                culled = _CulledTriangles(
                    *vertex_array(out), out, triangle_planes(vertices["p"][out])
                )
        texture = None
        shared = bool(batch.texture_key)
        if batch.texture_rgb is not None:
            texture = self._textures.get(batch.texture_key) if shared else None
            if texture is None:
                texture = self._texture(batch.texture_rgb)
                if shared:
                    self._textures[batch.texture_key] = texture
        return _GpuBatch(
            vao,
            culled,
            tuple(buffers),
            texture,
            tuple(batch.colour_rgba),
            surfaces,
            owns_texture=not shared,
        )

    def _texture(self, rgb: np.ndarray) -> moderngl.Texture:
        """An RGB uint8 image as a repeated, mipmapped GL texture (its first row at t = 0)."""
        th, tw = rgb.shape[:2]
        texture = self._ctx.texture((tw, th), 3, rgb.tobytes())
        texture.repeat_x = texture.repeat_y = True
        texture.build_mipmaps()
        texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        texture.anisotropy = self._anisotropy
        return texture

    @property
    def texture_count(self) -> int:
        """GL textures kept by key (one per image)."""
        return len(self._textures)

    def render(
        self,
        scene: Scene,
        t_cam_from_map: np.ndarray,
        lighting: Lighting | None = None,
        background_rgba: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    ) -> Frame:
        """Draw ``scene`` seen from ``t_cam_from_map`` (4×4); returns colour, ids and depth."""
        t = np.asarray(t_cam_from_map, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise RenderError(f"t_cam_from_map must be a finite 4x4 matrix, got shape {t.shape}")
        if scene.ctx is not self._ctx:
            raise RenderError("this scene was uploaded by another Renderer")
        # Several renderers may live in one process (one GL context each): make ours current.
        with self._ctx:
            return self._render(scene, t, lighting or Lighting(), background_rgba)

    def _render(
        self,
        scene: Scene,
        t: np.ndarray,
        lighting: Lighting,
        background_rgba: tuple[float, float, float, float],
    ) -> Frame:
        to_light = np.asarray(lighting.to_light_map, dtype=np.float64)
        to_light = to_light / max(np.linalg.norm(to_light), 1e-12)
        eye_map = -t[:3, :3].T @ t[:3, 3]
        cam_from_map = t.T.astype(np.float32).tobytes()
        for textured, prog in self._programs.items():
            prog["u_cam_from_map"].write(cam_from_map)
            prog["u_to_light_map"].value = tuple(to_light)
            prog["u_eye_map"].value = tuple(eye_map)
            prog["u_ambient"].value = float(lighting.ambient)
            prog["u_diffuse"].value = float(lighting.diffuse)
            if textured:
                prog["u_texture"].value = 0

        ctx = self._ctx
        if any(background_rgba):
            self._fbo_colour.clear(*background_rgba, depth=1.0)
            self._fbo_ids.clear(0.0, 0.0, 0.0, 0.0)
        else:
            # All zero (the overlay's background): one clear of every attachment, which llvmpipe
            # folds into the drawing instead of a separate pass over each buffer.
            self._fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self._fbo.use()
        ctx.disable(moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.front_face = "cw"  # the projection mirrors the winding (module docstring)
        near = np.zeros(0, bool)
        if scene.closed is not None:
            near = near_eye(scene.closed, eye_map, self._near_reach_m)
        for b in scene.batches:
            self._programs[b.texture is not None]["u_colour"].value = b.colour_rgba
            if b.texture is not None:
                b.texture.use(0)
            if b.culled is not None and not near[b.surfaces].any():
                ctx.enable(moderngl.CULL_FACE)
                count = b.culled.write_front(eye_map)
                if count:
                    b.culled.vao.render(moderngl.TRIANGLES, vertices=count)
            else:
                ctx.disable(moderngl.CULL_FACE)
                b.vao.render(moderngl.TRIANGLES)
        return self._read(background_rgba)

    def _read(self, background_rgba: tuple[float, float, float, float]) -> Frame:
        h, w = self._ids_buf.shape
        if self._warp is None:
            colour = np.empty((h, w, 4), np.uint8)
            ids = np.empty((h, w), np.int32)
            window_depth = np.empty((h, w), np.uint32)
        else:
            colour, ids, window_depth = self._colour_buf, self._ids_buf, self._window_depth_buf
        self._fbo.read_into(colour, components=4, attachment=0)
        self._fbo.read_into(ids, components=1, attachment=1, dtype="i4")
        # As uint32: half the cost of Mesa's conversion to float.
        self._fbo.read_into(window_depth, components=1, attachment=-1, dtype="u4")
        if self._warp is not None:
            bg = tuple(round(255 * c) for c in background_rgba)
            colour = cv2.remap(
                colour,
                self._warp.map_x,
                self._warp.map_y,
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=bg,
            )
            ids = self._nearest(ids)
            window_depth = self._nearest(window_depth)
        return Frame(colour, ids, window_depth, self.camera.near_m, self.camera.far_m)

    def _nearest(self, image: np.ndarray) -> np.ndarray:
        """A 32-bit H×W image warped by the nearest-pixel map, bit-exact (as pairs of uint16:
        cv2.remap takes no 32-bit integers)."""
        h, w = image.shape
        halves = cv2.remap(
            image.view(np.uint16).reshape(h, w, 2), self._warp.nearest, None, cv2.INTER_NEAREST
        )
        return halves.view(image.dtype).reshape(halves.shape[:2])

    def release(self) -> None:
        """Free the GL context and its buffers."""
        self._ctx.release()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()
