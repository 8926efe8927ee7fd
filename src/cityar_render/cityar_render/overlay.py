"""The overlay: the store's scene batched per material, rendered and composited on the camera frame.

Scene (thesis 4.2.2, draw-call batching)
    The store answers a selection with meshes per material, each triangle carrying the index of
    its CityGML object (:class:`~cityar_store.scene.Scene`). :func:`batches_per_material` merges
    every mesh of one material into one :class:`~cityar_render.renderer.Batch` (one draw call)
    and keeps the triangle → object index as the batch's object ids, so the id buffer still
    names the object.

Styles (:class:`OverlayStyle`), all on RGB uint8 camera frames of the rendered size
    ``shaded``  the lit model blended over the frame (opacity ``alpha`` × the material's alpha);
    ``edges``   only the model's edges: object boundaries in the id buffer, creases and depth jumps
                (where 1/z stops being affine in the image, i.e. the surface plane changes);
    ``xray``    the hull (:data:`XRAY_OCCLUDER_CLASSES`) as a faint tint plus edges, the other
                objects (doors, windows, furniture, installations) shaded where visible and
                *dimmed* where the hull hides them — the thesis's occlusion future work. The hidden
                parts come from a second render of only those objects: a pixel is occluded where
                their nearest surface lies behind the full scene's.

Frames and units as in :mod:`cityar_render.renderer`: vertices in ``map`` (m, float32), pose
``t_cam_from_map`` (4×4), depth = camera z (m).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import cv2
import numpy as np

from cityar_render.errors import RenderError
from cityar_render.renderer import Batch, Frame, Lighting, Renderer
from cityar_render.renderer import Scene as UploadedScene
from cityar_render.texture_images import TextureImages
from cityar_ros.camera_model import CameraModel
from cityar_store.scene import MeshBatch, Scene

# CityGML classes that form a hull: what x-ray looks through (a building's outer shell seen from
# outside, a room's walls, floor and ceiling from inside it).
XRAY_OCCLUDER_CLASSES = frozenset(
    {
        "Building",
        "BuildingPart",
        "WallSurface",
        "RoofSurface",
        "GroundSurface",
        "ClosureSurface",
        "OuterCeilingSurface",
        "OuterFloorSurface",
        "TINRelief",
        "ReliefFeature",
        "Room",
        "InteriorWallSurface",
        "FloorSurface",
        "CeilingSurface",
    }
)


class OverlayStyle(StrEnum):
    """How the model is drawn over the camera frame (see the module docstring)."""

    SHADED = "shaded"
    EDGES = "edges"
    XRAY = "xray"


@dataclass(frozen=True)
class OverlayParams:
    """Opacities in [0, 1] and edge settings of the styles.

    ``alpha``: shaded model; ``edge_alpha``: edges; ``xray_hull_alpha``: the hull's tint in x-ray;
    ``xray_visible_alpha`` / ``xray_hidden_alpha``: x-ray objects where visible / where hidden
    (the dimming); ``edge_px``: edge width (px); ``crease``: change of the 1/z gradient per px,
    relative to 1/z, that counts as a crease or depth jump; ``occlusion_tol_m``: depth margin
    before a surface counts as hidden.
    """

    alpha: float = 0.5
    edge_alpha: float = 1.0
    xray_hull_alpha: float = 0.15
    xray_visible_alpha: float = 0.6
    xray_hidden_alpha: float = 0.3
    edge_px: int = 1
    crease: float = 2e-3
    occlusion_tol_m: float = 0.05


def batches_per_material(
    scene: Scene, keep_object: np.ndarray | None = None, textures: TextureImages | None = None
) -> list[Batch]:
    """One :class:`Batch` per material (one draw call each), object ids = indices into
    ``scene.object_ids``. ``keep_object`` (bool per object) drops the other objects' triangles.
    Triangles and batches are ordered near to far from ``scene.selected_at_map_m``. With
    ``textures``, a textured mesh whose image is read is drawn with it (its colour white, the
    material's alpha); without, or where the image is missing, in its colour."""
    n_objects = len(scene.object_ids)
    grouped: dict[str, list[MeshBatch]] = {}
    nearest: list[float] = []
    for mesh in scene.batches:
        grouped.setdefault(mesh.material_id, []).append(mesh)
    batches = []
    for material_id, meshes in grouped.items():
        positions = []
        ids = []
        st = []
        image = None
        if textures is not None and all(m.st is not None for m in meshes):
            image = textures.rgb(meshes[0].texture_path)
        for mesh in meshes:
            index = np.asarray(mesh.triangle_object_index, np.int64).ravel()
            vertices = np.asarray(mesh.vertices_map_m, np.float32).reshape(-1, 3, 3)
            if len(vertices) != len(index):
                raise RenderError(
                    f"material {material_id!r}: {len(index)} object indices for "
                    f"{len(vertices)} triangles"
                )
            if index.size and (index.min() < 0 or index.max() >= n_objects):
                raise RenderError(
                    f"material {material_id!r}: object index {int(index.max())} outside the "
                    f"scene's {n_objects} objects"
                )
            mesh_st = None if image is None else np.asarray(mesh.st, np.float32).reshape(-1, 3, 2)
            if keep_object is not None:
                kept = keep_object[index]
                vertices, index = vertices[kept], index[kept]
                mesh_st = None if mesh_st is None else mesh_st[kept]
            positions.append(vertices.reshape(-1, 3))
            ids.append(index)
            if mesh_st is not None:
                st.append(mesh_st)
        all_ids = np.concatenate(ids)
        if all_ids.size == 0:
            continue
        vertices = np.concatenate(positions).reshape(-1, 3, 3)
        # Nearest first from where the scene was selected (the camera is close by): the depth
        # test then rejects hidden fragments before shading them (less overdraw on llvmpipe).
        distance = np.linalg.norm(vertices.mean(axis=1) - scene.selected_at_map_m, axis=1)
        order = np.argsort(distance, kind="stable")
        colour = tuple(float(c) for c in meshes[0].diffuse_rgba)
        uv = None
        if image is not None:
            uv = np.concatenate(st)[order].reshape(-1, 2)
            colour = (1.0, 1.0, 1.0, colour[3])
        batches.append(
            Batch(
                positions_map_m=vertices[order].reshape(-1, 3),
                object_ids=all_ids[order].astype(np.int32),
                colour_rgba=colour,
                uv=uv,
                texture_rgb=image,
                name=material_id,
                texture_key="" if image is None else str(meshes[0].texture_path),
            )
        )
        nearest.append(float(distance.min()))
    return [batches[i] for i in np.argsort(nearest, kind="stable")]


def _blend_where(
    dst_rgb: np.ndarray, layer_rgb: np.ndarray, mask: np.ndarray, weight: float
) -> None:
    """In place: dst = dst·(1 − weight) + layer·weight where ``mask`` (uint8 H×W) is set."""
    if weight <= 0.0:
        return
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0 or h == 0:
        return
    roi = (slice(y, y + h), slice(x, x + w))
    blended = cv2.addWeighted(dst_rgb[roi], 1.0 - weight, layer_rgb[roi], weight, 0.0)
    cv2.copyTo(blended, mask[roi], dst_rgb[roi])


def _blend_alpha(dst_rgb: np.ndarray, layer_rgba: np.ndarray, scale: float) -> None:
    """In place: blend ``layer`` (RGBA uint8) with per-pixel opacity ``scale``·alpha/255.

    One opacity (opaque materials, no warp) is one masked addWeighted; several (translucent
    materials, or the distortion warp interpolating alpha at silhouettes) one per-pixel
    cv2.blendLinear over the model's bounding box, ~4× faster than a pass per opacity.
    """
    alpha = cv2.extractChannel(layer_rgba, 3)
    x, y, w, h = cv2.boundingRect(alpha)
    if w == 0 or h == 0:
        return
    roi = (slice(y, y + h), slice(x, x + w))
    alpha, layer_rgb, dst = alpha[roi], _rgb(layer_rgba[roi]), dst_rgb[roi]
    hist = cv2.calcHist([alpha], [0], None, [256], [0, 256]).ravel()
    levels = np.flatnonzero(hist[1:]) + 1
    if levels.size == 1:
        mask = cv2.compare(alpha, int(levels[0]), cv2.CMP_EQ)
        _blend_where(dst, layer_rgb, mask, scale * levels[0] / 255.0)
        return
    weight = cv2.multiply(alpha, scale / 255.0, dtype=cv2.CV_32F)
    dst[...] = cv2.blendLinear(layer_rgb, dst, weight, cv2.subtract(1.0, weight))


def _rgb(colour_rgba: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(colour_rgba, cv2.COLOR_RGBA2RGB)


# Creases are found where the gradient of 1/z left and right of a pixel (over this many px)
# differs: on one plane 1/z is affine in the undistorted image, so the difference vanishes.
_CREASE_SPAN_PX = 3
_D2_U = np.zeros((1, 2 * _CREASE_SPAN_PX + 1), np.float32)
_D2_U[0, [0, -1]], _D2_U[0, _CREASE_SPAN_PX] = 1.0, -2.0
_D1_U = np.zeros_like(_D2_U)
_D1_U[0, 0], _D1_U[0, -1] = -0.5, 0.5
# After the distortion warp the depth is sampled at the nearest undistorted pixel, which puts a
# staircase of up to ±½ px times the gradient (in any direction: the warp bends rows and
# columns) into 1/z; a crease must stand out of it by this factor of the local gradient.
_WARP_STAIRCASE_GAIN = 0.8


def _crease_edges(
    inv: np.ndarray, ids: np.ndarray, threshold: np.ndarray, vertical: bool
) -> np.ndarray:
    """Creases and self-occlusions along rows (or columns): thin, local maxima of the 1/z
    second difference over ±_CREASE_SPAN_PX above ``threshold``, where the stencil stays on
    one object."""
    d2_kernel = _D2_U.T if vertical else _D2_U
    d2 = cv2.absdiff(cv2.filter2D(inv, -1, d2_kernel, borderType=cv2.BORDER_REPLICATE), 0.0)
    s = _CREASE_SPAN_PX
    same = _same_id_at_span(ids, s * ids.shape[1] if vertical else s)
    if vertical:
        same[:s] = same[-s:] = False
    else:
        same[:, :s] = same[:, -s:] = False
    same &= d2 > threshold
    np.multiply(d2, same, out=d2)
    window = np.ones((2 * s + 1, 1) if vertical else (1, 2 * s + 1), np.uint8)
    return (d2 > 0.0) & (d2 >= cv2.dilate(d2, window))


def _gradient_span(inv: np.ndarray) -> np.ndarray:
    """|∂(1/z)/∂u| + |∂(1/z)/∂v| times _CREASE_SPAN_PX (central differences over the span)."""
    du = cv2.filter2D(inv, -1, _D1_U, borderType=cv2.BORDER_REPLICATE)
    dv = cv2.filter2D(inv, -1, _D1_U.T, borderType=cv2.BORDER_REPLICATE)
    return cv2.absdiff(du, 0.0) + cv2.absdiff(dv, 0.0)


def _same_id_at_span(ids: np.ndarray, step: int) -> np.ndarray:
    """Where the flat (row-major) neighbours ``step`` elements before and after a pixel carry its
    id (H×W bool; False in the first and last ``step`` elements, the caller clears the wrapped
    rows or columns). Compared on the flat array: numpy's column-sliced 2D comparison is ~6×
    slower at 720p."""
    flat = np.ascontiguousarray(ids).ravel()
    same = np.zeros(flat.size, bool)
    if flat.size > 2 * step:
        centre = flat[step:-step]
        inner = same[step:-step]
        np.equal(flat[: -2 * step], centre, out=inner)
        inner &= flat[2 * step :] == centre
    return same.reshape(ids.shape)


def _object_boundaries(ids: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Where the id changes to the right or below: the first pixel of the pair, or the second
    where the first is background (the caller keeps model pixels only). A boundary is so drawn
    one pixel wide, on the first object or on the model side of the silhouette.

    Computed on the flat (row-major) arrays, the last column's wrap to the next row cleared:
    numpy compares column-sliced 2D views several times slower."""
    h, w = ids.shape
    flat = np.ascontiguousarray(ids).ravel()
    on_background = np.ascontiguousarray(background).ravel()
    edges = np.zeros(flat.size, bool)
    for step, along_rows in ((1, True), (w, False)):
        if flat.size <= step:
            continue
        change = np.not_equal(flat[:-step], flat[step:])
        if along_rows:
            change[w - 1 :: w] = False
        edges[:-step] |= change
        change &= on_background[:-step]
        edges[step:] |= change
    return edges.reshape(h, w)


def edge_mask(
    ids: np.ndarray, depth_m: np.ndarray, params: OverlayParams, warped: bool = False
) -> np.ndarray:
    """(H, W) bool on model pixels: object boundaries (id changes), creases and depth jumps.

    On one plane 1/z is affine in (u, v) of the undistorted image, so its second differences
    vanish inside a face and not where the surface plane changes (a crease) or jumps (an
    occluding contour). ``warped``: the rendering went through the distortion warp (its depth
    is nearest-sampled), so the test allows for the sampling staircase.
    """
    ids = np.asarray(ids)
    first = ids > 0
    inv = np.divide(1.0, np.asarray(depth_m, np.float32), dtype=np.float32)  # 0 on background
    threshold = inv * np.float32(params.crease * _CREASE_SPAN_PX)
    if warped:
        threshold += np.float32(_WARP_STAIRCASE_GAIN) * _gradient_span(inv)
    edges = _object_boundaries(ids, ~first)
    edges |= _crease_edges(inv, ids, threshold, vertical=False)
    edges |= _crease_edges(inv, ids, threshold, vertical=True)
    edges &= first
    if params.edge_px > 1:
        kernel = np.ones((params.edge_px, params.edge_px), np.uint8)
        edges = cv2.dilate(edges.view(np.uint8), kernel).view(bool)
    return edges


def _draw_edges(
    dst_rgb: np.ndarray, edges: np.ndarray, colour_rgba: np.ndarray, weight: float
) -> None:
    """In place (``dst_rgb`` contiguous): edges in the material colour brought to full
    brightness (visible on dark shading), blended with ``weight``.

    Only the edge pixels are gathered and blended (as an N×1 image, through the same cv2 calls):
    edges are a few per cent of a frame, and the whole model's bounding box cost 4.5 ms at 720p.
    """
    if weight <= 0.0:
        return
    at = np.flatnonzero(edges)
    if at.size == 0:
        return
    dst = dst_rgb.reshape(-1, 3)
    rgb = np.ascontiguousarray(colour_rgba.reshape(-1, 4)[at, :3]).reshape(-1, 1, 3)
    gain = cv2.LUT(rgb.max(axis=2), _BRIGHTEN_GAIN)
    bright = cv2.multiply(rgb, cv2.merge([gain, gain, gain]), dtype=cv2.CV_8U)
    blended = cv2.addWeighted(dst[at].reshape(-1, 1, 3), 1.0 - weight, bright, weight, 0.0)
    dst[at] = blended.reshape(-1, 3)


# Gain that brings a colour whose largest channel is the index to 255.
_BRIGHTEN_GAIN = (255.0 / np.maximum(np.arange(256), 1)).astype(np.float32)


def _check(camera_rgb: np.ndarray, frame: Frame) -> None:
    if camera_rgb.dtype != np.uint8 or camera_rgb.ndim != 3 or camera_rgb.shape[2] != 3:
        raise RenderError(f"camera frame must be uint8 HxWx3 RGB, got {camera_rgb.shape}")
    if camera_rgb.shape[:2] != frame.ids.shape:
        raise RenderError(
            f"camera frame {camera_rgb.shape[1]}x{camera_rgb.shape[0]} differs from the "
            f"rendering {frame.ids.shape[1]}x{frame.ids.shape[0]}"
        )


def composite_shaded(
    camera_rgb: np.ndarray, frame: Frame, params: OverlayParams = OverlayParams()
) -> np.ndarray:
    """The lit model blended over the camera frame (RGB uint8, a new array)."""
    _check(camera_rgb, frame)
    out = camera_rgb.copy()
    # The renderer clears to alpha 0, so the background is never blended.
    _blend_alpha(out, frame.colour_rgba, params.alpha)
    return out


def composite_edges(
    camera_rgb: np.ndarray,
    frame: Frame,
    params: OverlayParams = OverlayParams(),
    warped: bool = False,
) -> np.ndarray:
    """Only the model's edges over the camera frame (RGB uint8, a new array); ``warped`` as in
    :func:`edge_mask`."""
    _check(camera_rgb, frame)
    out = camera_rgb.copy()
    edges = edge_mask(frame.ids, frame.depth_m, params, warped)
    _draw_edges(out, edges, frame.colour_rgba, params.edge_alpha)
    return out


def composite_xray(
    camera_rgb: np.ndarray,
    frame: Frame,
    inner: Frame | None,
    hull_object: np.ndarray,
    params: OverlayParams = OverlayParams(),
    warped: bool = False,
) -> np.ndarray:
    """X-ray (RGB uint8, a new array): ``frame`` is the full scene, ``inner`` the render of the
    non-hull objects only (None when there are none), ``hull_object`` (bool per object index)
    says which form the hull; ``warped`` as in :func:`edge_mask`."""
    _check(camera_rgb, frame)
    if inner is not None and inner.ids.shape != frame.ids.shape:
        raise RenderError("x-ray: the inner rendering differs in size from the full one")
    lookup = np.concatenate([[False], np.asarray(hull_object, bool)])
    front_is_hull = np.take(lookup, frame.ids)  # a third faster than indexing
    if inner is None:
        hidden = np.zeros(frame.ids.shape, bool)
    else:
        hidden = (inner.ids > 0) & (inner.depth_m > frame.depth_m + params.occlusion_tol_m)

    out = camera_rgb.copy()
    front_rgb = _rgb(frame.colour_rgba)
    _blend_where(out, front_rgb, front_is_hull.view(np.uint8), params.xray_hull_alpha)
    visible_inner = (frame.ids > 0) & ~front_is_hull
    _blend_where(out, front_rgb, visible_inner.view(np.uint8), params.xray_visible_alpha)
    if inner is not None and hidden.any():
        _blend_where(out, _rgb(inner.colour_rgba), hidden.view(np.uint8), params.xray_hidden_alpha)
        inner_edges = edge_mask(inner.ids, inner.depth_m, params, warped) & hidden
        _draw_edges(out, inner_edges, inner.colour_rgba, params.xray_hidden_alpha)
    hull_edges = edge_mask(frame.ids, frame.depth_m, params, warped) & front_is_hull
    _draw_edges(out, hull_edges, frame.colour_rgba, params.edge_alpha)
    return out


@dataclass
class Overlay:
    """One composited frame: ``augmented_rgb`` (H, W, 3 uint8) and the full scene's rendering
    (its ``ids`` feed picking)."""

    augmented_rgb: np.ndarray
    frame: Frame


class OverlayRenderer:
    """A :class:`Renderer` for one camera plus the current scene; renders and composites.

    ``supersample`` 1 (the default) renders even a distorted camera's undistorted image at the
    output focal length: a quarter of the fragment work of the renderer's own default (2 with
    distortion) for silhouettes within a pixel (measured: 0.4 differing pixels per silhouette
    pixel against a 4× render, 0.12 at 2×); None takes the renderer's default.
    ``draw_textures``: draw the scene's textures whose images are found (each read and uploaded
    once, mipmapped; ``textures.missing`` names those not found); False: every mesh in its
    colour. Owns an EGL context: create, use and release it on one thread.
    """

    def __init__(
        self,
        camera: CameraModel,
        params: OverlayParams = OverlayParams(),
        supersample: float | None = 1.0,
        draw_textures: bool = True,
    ) -> None:
        self.camera = camera
        self.params = params
        self.textures = TextureImages() if draw_textures else None
        self._renderer = Renderer(camera, supersample=supersample)
        self.scene: Scene | None = None
        self._full: UploadedScene | None = None
        self._inner: UploadedScene | None = None
        self._hull_object = np.zeros(0, bool)

    @property
    def gl_renderer(self) -> str:
        return self._renderer.gl_renderer

    @property
    def warped(self) -> bool:
        """True when renderings go through the distortion (or supersampling) warp."""
        return self._renderer.internal_size != (self.camera.width, self.camera.height)

    @property
    def draw_calls(self) -> int:
        """Draw calls of the full scene per frame (one per material)."""
        return 0 if self._full is None else self._full.draw_calls

    def set_scene(self, scene: Scene) -> None:
        """Replace the scene (uploads it once; the x-ray part is uploaded on first use)."""
        self._release_scene()
        self.scene = scene
        self._hull_object = np.array(
            [c in XRAY_OCCLUDER_CLASSES for c in scene.object_classes], bool
        )
        self._full = self._renderer.upload(batches_per_material(scene, textures=self.textures))

    def _inner_scene(self) -> UploadedScene | None:
        """The non-hull objects on the GPU (uploaded on first use), None when there are none."""
        if self._inner is None and self.scene is not None and not self._hull_object.all():
            self._inner = self._renderer.upload(
                batches_per_material(
                    self.scene, keep_object=~self._hull_object, textures=self.textures
                )
            )
        return self._inner

    def render(self, t_cam_from_map: np.ndarray, lighting: Lighting | None = None) -> Frame:
        """The full scene's colour, ids and depth from ``t_cam_from_map``."""
        if self._full is None:
            raise RenderError("no scene to render: set_scene first")
        return self._renderer.render(self._full, t_cam_from_map, lighting)

    def overlay(
        self,
        camera_rgb: np.ndarray,
        t_cam_from_map: np.ndarray,
        style: OverlayStyle | str = OverlayStyle.SHADED,
        lighting: Lighting | None = None,
    ) -> Overlay:
        """Render from ``t_cam_from_map`` and composite on ``camera_rgb`` in ``style``."""
        style = parse_style(style) if isinstance(style, str) else style
        frame = self.render(t_cam_from_map, lighting)
        if style is OverlayStyle.SHADED:
            out = composite_shaded(camera_rgb, frame, self.params)
        elif style is OverlayStyle.EDGES:
            out = composite_edges(camera_rgb, frame, self.params, self.warped)
        else:
            inner_scene = self._inner_scene()
            inner = (
                None
                if inner_scene is None
                else self._renderer.render(inner_scene, t_cam_from_map, lighting)
            )
            out = composite_xray(
                camera_rgb, frame, inner, self._hull_object, self.params, self.warped
            )
        return Overlay(augmented_rgb=out, frame=frame)

    def _release_scene(self) -> None:
        for scene in (self._full, self._inner):
            if scene is not None:
                scene.release()
        self._full = self._inner = None

    def release(self) -> None:
        """Free the scene and the GL context."""
        self._release_scene()
        self._renderer.release()

    def __enter__(self) -> OverlayRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def parse_style(name: str) -> OverlayStyle:
    """The style named ``name``; a :class:`RenderError` listing the choices otherwise."""
    try:
        return OverlayStyle(name)
    except ValueError:
        choices = ", ".join(s.value for s in OverlayStyle)
        raise RenderError(f"unknown overlay style {name!r}; choose one of {choices}") from None
