"""Scenes of boxes for the overlay tests: a camera on the ground looking north."""

from __future__ import annotations

import numpy as np

from cityar_store.scene import MeshBatch, Scene

K = np.array([[520.0, 0.0, 318.0], [0.0, 520.0, 242.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.12, 0.05, 0.001, -0.0005, 0.0])


def box_triangles(
    centre: tuple[float, float, float], size: tuple[float, float, float]
) -> np.ndarray:
    """(36, 3) float32 triangle soup of an axis-aligned box in map (m)."""
    c, s = np.asarray(centre, float), np.asarray(size, float) / 2.0
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * s + c
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [corners[[a, b, cc]] for a, b, cc, d in faces] + [
        corners[[a, cc, d]] for a, b, cc, d in faces
    ]
    return np.concatenate(tris).astype(np.float32)


def t_cam_from_map_looking_north(position_map_m: tuple[float, float, float]) -> np.ndarray:
    """camera_optical (x right, y down, z forward) at ``position_map_m``, looking north (+y)."""
    r = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = -r @ np.asarray(position_map_m, float)
    return t


def scene_of_batches(
    object_ids: list[str],
    object_classes: list[str],
    batches: list[MeshBatch],
    polygon_count: int,
    selected_at_map_m: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
) -> Scene:
    """An ``outside`` selection of ``batches`` (no building, room or terrain) in a map frame
    whose origin is the model CRS's, selected at ``selected_at_map_m`` (map, m)."""
    return Scene(
        case="outside",
        city_model_id="",
        building_id="",
        room_id="",
        origin_model_m=np.zeros(3),
        srid=0,
        object_ids=object_ids,
        object_classes=object_classes,
        batches=batches,
        polygon_count=polygon_count,
        terrain_points_map_m=np.zeros((0, 3)),
        selected_at_map_m=np.asarray(selected_at_map_m, np.float64),
    )


def scene_of_boxes(
    boxes: list[tuple[str, str, str, tuple[float, float, float], tuple[float, float, float]]],
    colours: dict[str, tuple[float, float, float, float]],
    meshes_per_box: int = 1,
    selected_at_map_m: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
) -> Scene:
    """Boxes (gml id, class, material, centre, size), six polygons each; each box's triangles
    split over ``meshes_per_box`` meshes so batching has something to merge."""
    meshes = []
    for index, (_, _, material, centre, size) in enumerate(boxes):
        tris = box_triangles(centre, size).reshape(12, 3, 3)
        for part in np.array_split(np.arange(12), meshes_per_box):
            meshes.append(
                MeshBatch(
                    material_id=material,
                    diffuse_rgba=colours[material],
                    vertices_map_m=tris[part].reshape(-1, 3),
                    triangle_object_index=np.full(len(part), index, np.uint32),
                )
            )
    return scene_of_batches(
        [b[0] for b in boxes],
        [b[1] for b in boxes],
        meshes,
        polygon_count=6 * len(boxes),
        selected_at_map_m=selected_at_map_m,
    )
