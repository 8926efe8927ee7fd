"""Message ↔ numpy conversions shared by the node shells (ROS quaternions are x y z w; cores use
w x y z, docs/CONVENTIONS.md)."""

from __future__ import annotations

import array
from typing import Any, NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, Quaternion
from scipy.spatial.transform import Rotation

from cityar_ros.errors import RosError


def stamp_to_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(stamp_ns: int) -> Time:
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def quat_msg_to_wxyz(q: Quaternion) -> np.ndarray:
    return np.array([q.w, q.x, q.y, q.z])


def pose_msg_to_rt(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """(r_parent_from_child 3×3, p_parent_child_m 3) of a Pose."""
    q = pose.orientation
    r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    p = np.array([pose.position.x, pose.position.y, pose.position.z])
    return r, p


def rt_to_pose_msg(r: np.ndarray, p: np.ndarray) -> Pose:
    x, y, z, w = Rotation.from_matrix(r).as_quat()
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
        float(x),
        float(y),
        float(z),
        float(w),
    )
    return pose


class MeshFields(NamedTuple):
    """A cityar_msgs/MeshBatch as numpy, map frame: ``vertices_map_m`` (3·T)×3 float32 (m, three
    per triangle), ``triangle_object_index`` (T,) uint32, ``st`` (3·T)×2 float32 texture
    coordinates or None (untextured), ``texture_path`` the image file or None (untextured, or
    its image is no file)."""

    material_id: str
    diffuse_rgba: tuple[float, float, float, float]
    vertices_map_m: np.ndarray
    triangle_object_index: np.ndarray
    st: np.ndarray | None
    texture_path: str | None


def mesh_batch_to_msg(mesh: MeshFields) -> Any:
    """The cityar_msgs/MeshBatch of ``mesh``; its arrays go in as ``array.array`` (a fraction of
    the cost of rclpy's per-element checks on lists, docs/PLATFORM.md)."""
    from cityar_msgs.msg import MeshBatch

    msg = MeshBatch()
    msg.material_id = mesh.material_id
    msg.diffuse_rgba = np.asarray(mesh.diffuse_rgba, dtype=np.float32)
    msg.vertices_map_m = _packed("f", mesh.vertices_map_m, np.float32)
    msg.triangle_object_index = _packed("I", mesh.triangle_object_index, np.uint32)
    if mesh.st is not None:
        msg.st = _packed("f", mesh.st, np.float32)
    msg.texture_path = mesh.texture_path or ""
    return msg


def mesh_batch_from_msg(msg: Any) -> MeshFields:
    """A cityar_msgs/MeshBatch as :class:`MeshFields`, arrays viewed, not copied. RosError when
    its array lengths disagree (not three vertices per triangle, not two texture coordinates
    per vertex)."""
    vertices = np.frombuffer(msg.vertices_map_m, np.float32)
    index = np.frombuffer(msg.triangle_object_index, np.uint32)
    st = np.frombuffer(msg.st, np.float32)
    where = f"MeshBatch {msg.material_id!r}"
    if vertices.size != 9 * index.size:
        raise RosError(
            f"{where}: {vertices.size} vertex coordinates for {index.size} triangles "
            "(nine per triangle)"
        )
    if st.size not in (0, 6 * index.size):
        raise RosError(
            f"{where}: {st.size} texture coordinates for {3 * index.size} vertices "
            "(two per vertex, or none)"
        )
    textured = st.size > 0
    return MeshFields(
        material_id=msg.material_id,
        diffuse_rgba=tuple(float(c) for c in msg.diffuse_rgba),  # type: ignore[arg-type]
        vertices_map_m=vertices.reshape(-1, 3),
        triangle_object_index=index,
        st=st.reshape(-1, 2) if textured else None,
        texture_path=msg.texture_path if textured and msg.texture_path else None,
    )


def _packed(typecode: str, values: np.ndarray, dtype: type) -> array.array:
    out = array.array(typecode)
    out.frombytes(np.ascontiguousarray(values, dtype=dtype).tobytes())
    return out
