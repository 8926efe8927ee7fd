"""The simulator on the shared LOD4 model: bags read back, rates, determinism, truth vs pixels."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from cityar_render.errors import RenderError
from cityar_render.renderer import Batch, Renderer
from cityar_sim.phone_camera import nexus5_camera
from cityar_sim.sim_trajectories import look_around_turns
from cityar_sim.sim_world import load_sim_world
from cityar_sim.simulate import (
    DOOR_FREE_SCENES,
    SimulationRequest,
    simulate_bag,
    simulate_door_images,
)
from cityar_testing.render_truth_check import misclassified_far_from_edge

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def world(lod4_db):
    return load_sim_world(lod4_db)


@pytest.fixture(scope="module")
def approach_bag(world, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bags") / "approach"
    simulate_bag(world, SimulationRequest("door-approach", seed=5, fps=2.0, light="good"), out)
    return out


def read_all(bag: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def test_bag_reads_back_with_rosbags_and_mcap(approach_bag):
    msgs = read_all(approach_bag)
    expected = {
        "/phone/camera/image_raw/compressed",
        "/phone/camera/camera_info",
        "/phone/imu/data_raw",
        "/phone/imu/mag",
        "/ground_truth/camera_pose",
        "/ground_truth/imu_pose",
        "/ground_truth/doors",
    }
    assert expected <= set(msgs)
    assert "/phone/fix" not in msgs  # indoors: no GNSS fix
    mcap_file = next(approach_bag.glob("*.mcap"))
    with mcap_file.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        counts = {
            summary.channels[c].topic: n
            for c, n in summary.statistics.channel_message_counts.items()
        }
    assert "cityar_msgs/msg/DoorDetections" in schemas
    assert counts == {k: len(v) for k, v in msgs.items()}
    info = msgs["/phone/camera/camera_info"][0][1]
    assert (info.width, info.height, info.distortion_model) == (320, 240, "plumb_bob")
    camera = nexus5_camera(320, 240)
    assert np.allclose(info.k.reshape(3, 3), camera.k) and np.allclose(info.d, camera.dist)
    jpeg = msgs["/phone/camera/image_raw/compressed"][0][1]
    assert jpeg.format == "jpeg" and jpeg.header.frame_id == "camera_optical"
    img = cv2.imdecode(jpeg.data, cv2.IMREAD_COLOR)
    assert img.shape == (240, 320, 3) and img.std() > 10
    imu = msgs["/phone/imu/data_raw"][0][1]
    assert imu.orientation_covariance[0] == -1.0 and imu.header.frame_id == "phone_imu"
    # At rest in the first second the accelerometer reads +g up the phone's axes.
    acc = np.array(
        [
            [m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z]
            for _, m in msgs["/phone/imu/data_raw"][:100]
        ]
    )
    assert abs(np.linalg.norm(acc.mean(axis=0)) - 9.81) < 0.2


def test_rates_and_durations_match_the_request(approach_bag):
    msgs = read_all(approach_bag)

    def rate_and_span(topic):
        t = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs[topic]])
        assert np.all(np.diff(t) > 0)
        return (len(t) - 1) / ((t[-1] - t[0]) * 1e-9), (t[-1] - t[0]) * 1e-9

    cam_rate, cam_span = rate_and_span("/phone/camera/image_raw/compressed")
    imu_rate, imu_span = rate_and_span("/phone/imu/data_raw")
    mag_rate, _ = rate_and_span("/phone/imu/mag")
    assert cam_rate == pytest.approx(2.0, rel=1e-6)
    assert imu_rate == pytest.approx(200.0, rel=0.01)
    assert mag_rate == pytest.approx(50.0, rel=0.02)
    # door-approach: 1 s still, 8-13 s walk, 0.5 s still.
    assert 9.0 < imu_span < 15.0 and imu_span - cam_span < 0.6
    for topic in ("/ground_truth/camera_pose", "/ground_truth/doors", "/phone/camera/camera_info"):
        assert len(msgs[topic]) == len(msgs["/phone/camera/image_raw/compressed"])
    # Bag timestamps are the header stamps.
    t_bag, m = msgs["/phone/camera/image_raw/compressed"][3]
    assert t_bag == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def test_camera_path_is_a_door_approach(approach_bag, world):
    msgs = read_all(approach_bag)
    door = world.doors[0]
    pos = np.array(
        [
            [m.pose.position.x, m.pose.position.y, m.pose.position.z]
            for _, m in msgs["/ground_truth/camera_pose"]
        ]
    )
    dist = np.linalg.norm(pos[:, :2] - door.centre_map_m[:2], axis=1)
    assert dist[0] > 7.5 and dist[-1] < 4.0
    height = pos[:, 2] - door.corners_map_m[:, 2].min()
    assert np.all((height > 1.35) & (height < 1.75))
    assert all(len(m.doors) <= 1 for _, m in msgs["/ground_truth/doors"])
    seen = [m for _, m in msgs["/ground_truth/doors"] if m.doors]
    assert len(seen) > 0.6 * len(msgs["/ground_truth/doors"])
    # Seen from inside the room, the door carries the room door's gml:id.
    assert {m.doors[0].door_id for m in seen} == {door.back_gml_id}


def test_true_corners_match_the_rendered_door_within_half_a_pixel(approach_bag, world):
    """The truth's corners are the model door's corners through the calibrated camera, and the
    renderer draws that door where the camera model puts it: no pixel is wrong by > 0.5 px."""
    msgs = read_all(approach_bag)
    camera = nexus5_camera(320, 240)
    door = world.doors[0]
    sel = world.object_ids == door.object_id
    batch = Batch(world.triangles_map_m[sel].reshape(-1, 3), world.object_ids[sel])
    poses = {t: m.pose for t, m in msgs["/ground_truth/camera_pose"]}
    checked = 0
    with Renderer(camera) as renderer:
        scene = renderer.upload([batch])
        for t, det in msgs["/ground_truth/doors"][::2]:
            if not det.doors:
                continue
            p = poses[t]
            t_map_from_cam = np.eye(4)
            t_map_from_cam[:3, :3] = Rotation.from_quat(
                [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
            ).as_matrix()
            t_map_from_cam[:3, 3] = [p.position.x, p.position.y, p.position.z]
            t_cam_from_map = np.linalg.inv(t_map_from_cam)
            truth = np.array([[c.x, c.y] for c in det.doors[0].corners_px])
            corners_cam = door.corners_map_m @ t_cam_from_map[:3, :3].T + t_cam_from_map[:3, 3]
            projected = camera.project(corners_cam)
            # Same corners, ordered as seen from the room (the door's back).
            assert np.allclose(truth, projected[[1, 0, 3, 2]], atol=1e-3)
            frame = renderer.render(scene, t_cam_from_map)
            far, area = misclassified_far_from_edge(
                frame.ids == door.object_id + 1, camera, t_cam_from_map, door.corners_map_m
            )
            assert area > 200 and far == 0, (t, far, area)
            checked += 1
    assert checked >= 4


def bag_digest(bag: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(bag.iterdir()):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def test_same_seed_same_bytes(world, tmp_path):
    req = SimulationRequest("door-approach", seed=11, width=160, height=120, fps=1.0)
    # The .mcap is named after the bag directory (and metadata.yaml says so): same name each time.
    bags = [tmp_path / run / "bag" for run in ("a", "b", "c")]
    for bag in bags:
        bag.parent.mkdir()
    simulate_bag(world, req, bags[0])
    simulate_bag(world, req, bags[1])
    other = SimulationRequest("door-approach", seed=12, width=160, height=120, fps=1.0)
    simulate_bag(world, other, bags[2])
    assert bag_digest(bags[0]) == bag_digest(bags[1])
    assert bag_digest(bags[0]) != bag_digest(bags[2])


def test_rest_is_still_and_outdoor_walk_has_gnss(world, tmp_path):
    simulate_bag(world, SimulationRequest("rest", seed=1, duration_s=6.0), tmp_path / "rest")
    msgs = read_all(tmp_path / "rest")
    assert len(msgs["/phone/camera/image_raw/compressed"]) == 6  # 1 fps
    assert len(msgs["/phone/imu/data_raw"]) == pytest.approx(1200, abs=2)
    q = np.array(
        [
            [m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w]
            for _, m in msgs["/ground_truth/imu_pose"]
        ]
    )
    assert np.allclose(np.abs(q @ q[0]), 1.0)
    gyro = np.array(
        [
            [m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
            for _, m in msgs["/phone/imu/data_raw"]
        ]
    )
    assert np.abs(gyro.mean(axis=0)).max() < 0.01  # only bias and noise

    simulate_bag(
        world, SimulationRequest("outdoor-walk", seed=2, fps=1.0, width=160), tmp_path / "walk"
    )
    msgs = read_all(tmp_path / "walk")
    fixes = msgs["/phone/fix"]
    assert len(fixes) >= 10 and len(msgs["/phone/fix/satellites"]) == len(fixes)
    lat = np.array([m.latitude for _, m in fixes])
    assert np.all((lat > 49.0) & (lat < 49.2))  # the model is in Karlsruhe (EPSG:25832)
    # Ellipsoidal, as phones report: the model height plus Karlsruhe's ~48 m of geoid.
    from cityar_import.geoid_heights import geoid_undulation_m

    lon = np.array([m.longitude for _, m in fixes])
    truth = msgs["/ground_truth/imu_pose"]
    true_z_m = world.origin_crs_m[2] + np.interp(
        [t for t, _ in fixes], [t for t, _ in truth], [m.pose.position.z for _, m in truth]
    )
    alt_m = np.array([m.altitude for _, m in fixes])
    # The cold start's vertical error is ~10 m over these 14 fixes, the geoid 48 m.
    assert np.median(alt_m - true_z_m) > 30.0
    assert abs(np.median(alt_m - geoid_undulation_m(lat, lon) - true_z_m)) < 20.0


def test_look_around_ends_where_it_started(world, tmp_path):
    simulate_bag(
        world, SimulationRequest("look-around", seed=3, fps=0.5, width=160), tmp_path / "look"
    )
    msgs = read_all(tmp_path / "look")
    q = [m.pose.orientation for _, m in msgs["/ground_truth/imu_pose"]]
    r0 = Rotation.from_quat([q[0].x, q[0].y, q[0].z, q[0].w])
    r1 = Rotation.from_quat([q[-1].x, q[-1].y, q[-1].z, q[-1].w])
    assert (r0.inv() * r1).magnitude() < 1e-6
    gz = np.array([m.angular_velocity for _, m in msgs["/phone/imu/data_raw"]], dtype=object)
    rates = np.array([[g.x, g.y, g.z] for g in gz])
    turned = np.sum(np.linalg.norm(rates, axis=1)) / 200.0
    assert turned > 6 * 2 * np.pi * 0.95  # six full turns
    # The attitude moves smoothly: no step between two truth samples much beyond its neighbours'
    # (switching the hand's sway on at once stepped it by 1.6° within 5 ms: a 6 rad/s spike).
    r = Rotation.from_quat([[o.x, o.y, o.z, o.w] for o in q])
    stamps = [m.header.stamp for _, m in msgs["/ground_truth/imu_pose"]]
    t_s = np.array([s.sec + s.nanosec * 1e-9 for s in stamps])
    rate = (r[:-1].inv() * r[1:]).magnitude() / np.diff(t_s)
    assert np.max(np.abs(np.diff(rate))) < 0.5  # rad/s from one sample to the next


def test_door_images_labels(world, tmp_path):
    labels = simulate_door_images(
        world,
        SimulationRequest("door-images", seed=4, count=6, width=240, height=180),
        tmp_path / "imgs",
    )
    data = json.loads((tmp_path / "imgs" / "labels.json").read_text())
    assert data == labels
    with_door = [i for i in data["images"] if not i["door_free"]]
    free = [i for i in data["images"] if i["door_free"]]
    assert len(with_door) == 6 and all(not i["doors"] for i in free)
    for item in with_door:
        assert item["tags"][0] in {"M1", "M2", "M3", "M4"} and item["tags"][1] in {"M5", "M6"}
        assert 2.9 < item["distance_m"] < 9.6 and item["angle_deg"] <= 70.5
        img = cv2.imread(str(tmp_path / "imgs" / item["image"]))
        assert img.shape == (180, 240, 3)
        for d in item["doors"]:
            c = np.array(d["corners"])
            assert np.all(c >= 0) and np.all(c[:, 0] <= 239) and np.all(c[:, 1] <= 179)
            # What the image shows of the door lies within its quadrilateral (a reveal only
            # takes away) and is most of it.
            shown = np.array(d["visible_outline"], np.float32)
            quad = c.astype(np.float32)
            overlap, _ = cv2.intersectConvexConvex(shown, quad)
            assert overlap >= 0.95 * cv2.contourArea(shown)
            assert (
                0.3 * cv2.contourArea(quad) < cv2.contourArea(shown) <= 1.05 * cv2.contourArea(quad)
            )


def test_more_door_free_images_leave_the_door_images_alone(world, tmp_path):
    """Door-free images beyond a quarter of the door images come from the varied scenes, drawn
    from their own random stream: the door images are the same bytes with or without them."""
    request = SimulationRequest("door-images", seed=4, count=4, width=160, height=120)
    plain = simulate_door_images(world, request, tmp_path / "plain")
    more = simulate_door_images(
        world, dataclasses.replace(request, door_free=2 * len(DOOR_FREE_SCENES)), tmp_path / "more"
    )
    for a, b in zip(plain["images"], more["images"], strict=False):
        if not a["door_free"]:
            assert a == b
            assert (tmp_path / "plain" / a["image"]).read_bytes() == (
                tmp_path / "more" / b["image"]
            ).read_bytes()
    extra = [i for i in more["images"] if i["door_free"] and "walls" not in i["tags"]]
    # Nearly every scene finds a door-free view (30 draws each); all scenes are represented.
    assert len(extra) >= 2 * len(DOOR_FREE_SCENES) - 2
    assert {i["tags"][1] for i in extra} == {s.tag for s in DOOR_FREE_SCENES}
    assert all(not i["doors"] and i["tags"][0] in {"M5", "M6"} for i in extra)
    names = [i["image"] for i in more["images"]]
    assert len(set(names)) == len(names)


def test_command_line_errors_are_messages(lod4_db, world, tmp_path):
    def cityar(*args):
        return subprocess.run(
            [sys.executable, "-m", "cityar_tracker.cli", "simulate", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )

    bad = cityar(str(tmp_path / "none.sqlite"), "--scenario", "rest", "--out", str(tmp_path / "o"))
    assert bad.returncode == 2 and "no city database" in bad.stderr
    assert "Traceback" not in bad.stderr
    # The same checks without a process: an existing --out and a non-4:3 size.
    (tmp_path / "exists").mkdir()
    with pytest.raises(RenderError, match="exists"):
        simulate_bag(world, SimulationRequest("rest", duration_s=1.0), tmp_path / "exists")
    with pytest.raises(RenderError, match="4:3"):
        simulate_bag(world, SimulationRequest("rest", width=300, height=300), tmp_path / "o")
    ok = cityar(
        str(lod4_db),
        "--scenario",
        "rest",
        "--out",
        str(tmp_path / "r"),
        "--duration",
        "2",
        "--width",
        "160",
    )
    assert ok.returncode == 0, ok.stderr
    summary = json.loads(ok.stdout)
    assert summary["counts"]["/phone/camera/image_raw/compressed"] == 2


def test_shipped_bag_is_a_small_door_approach():
    bag = REPO / "bags" / "door_approach_lod4"
    assert sum(f.stat().st_size for f in bag.iterdir()) <= 20 * 2**20
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        duration_s = reader.duration * 1e-9
        info = next(
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages(
                connections=[c for c in reader.connections if c.topic.endswith("camera_info")]
            )
        )
    assert (info.width, info.height) == (640, 480)
    assert 10.0 <= duration_s <= 15.0
    assert counts["/phone/camera/image_raw/compressed"] / duration_s == pytest.approx(10, rel=0.02)
    assert counts["/phone/imu/data_raw"] / duration_s == pytest.approx(200, rel=0.02)
    with next(bag.glob("*.mcap")).open("rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.message_count == sum(counts.values())


def test_look_around_duration_sets_the_turns(world, tmp_path):
    assert [look_around_turns(s) for s in (1.0, 28.0, 60.0, 61.0)] == [2, 6, 14, 14]
    simulate_bag(
        world,
        SimulationRequest("look-around", seed=3, fps=0.5, width=160, duration_s=20.0),
        tmp_path / "look20",
    )
    msgs = read_all(tmp_path / "look20")
    stamps = [
        m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        for _, m in msgs["/ground_truth/imu_pose"]
    ]
    assert stamps[-1] - stamps[0] == pytest.approx(20.0, abs=0.1)
