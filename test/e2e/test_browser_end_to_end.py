"""End to end through a real browser: a simulated phone in Chromium, bridge, recording, graph.

The simulator renders a door approach in the shipped LOD4 model (`cityar simulate`); its frames
become Chromium's fake camera, its IMU, magnetometer and GNSS (drawn along the same trajectory)
Chromium's virtual sensors and geolocation, set in real time over the DevTools protocol. The
bridge's page streams them into ROS, `cityar record` records the session, and `cityar demo
--bag` replays the recording through the whole graph, as the README tells a user to do with
their own recording. Checked is what the user would check: four sensor streams at plausible
rates in the bag, the camera frames in step with the sensors, an .rrd with augmented frames, a
report that says what it could score without truth, and door fixes (the frames show the door
where the sensors say the phone is).
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from cityar_ros import topics
from cityar_sim.phone_camera import nexus5_camera
from cityar_testing.bridge_harness import (
    CHROMIUM,
    BridgeProcess,
    Chromium,
    override_sensors,
    stamp_ns,
)
from cityar_testing.simulated_phone import (
    SensorPlay,
    SimulatedPhone,
    calibration_yaml,
    play_sensors,
    simulated_phone,
)

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="chromium not installed"),
]

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "data" / "citygml" / "lod4_building_v2.gml"
# `make bags`' recipe (the shipped bag's door approach) unless another seed is asked for.
SEED = int(os.environ.get("CITYAR_E2E_SEED", "7"))
WIDTH, HEIGHT = 640, 480
DURATION_S = 8.0  # 1 s still, then 7 s of the walk toward the door (8.8 m → ~5 m)
STREAMS = (topics.IMU_RAW, topics.MAG, topics.FIX, topics.CAMERA_IMAGE_COMPRESSED)
RECORDED = (*STREAMS, topics.CAMERA_INFO, topics.PHONE_ORIENTATION)


def _simulator(db: Path, out: Path) -> subprocess.Popen:
    """`cityar simulate` of the door approach, started (its output captured)."""
    return subprocess.Popen(
        [
            sys.executable, "-m", "cityar_tracker.cli", "simulate", str(db),
            "--scenario", "door-approach", "--out", str(out), "--seed", str(SEED),
            "--width", str(WIDTH), "--height", str(HEIGHT), "--fps", "10", "--light", "good",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip


def _demo(
    bag: Path, out: Path, env: dict[str, str], timeout_s: float
) -> subprocess.CompletedProcess[str]:
    """`cityar demo --bag BAG` in its own process group: a demo that overruns is stopped with
    the graph it launched (SIGINT to the group, as Ctrl-C; then SIGKILL)."""
    command = [
        sys.executable, "-m", "cityar_tracker.cli", "demo", "--bag", str(bag),
        "--model", str(MODEL), "--out", str(out),
    ]  # fmt: skip
    proc = subprocess.Popen(
        command,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.communicate(timeout=10.0)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.communicate()
    return subprocess.CompletedProcess(command, proc.returncode, stdout, stderr)


class Recorder:
    """`cityar record` of the phone topics, its log in a file (read while it runs)."""

    def __init__(self, env: dict[str, str], out: Path, log: Path) -> None:
        self.log = log
        with log.open("w") as sink:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "cityar_tracker.cli", "record", str(out), "--topics",
                 *RECORDED],
                env=env,
                stdout=sink,
                stderr=subprocess.STDOUT,
            )  # fmt: skip

    def wait_subscribed(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            text = self.log.read_text()
            if all(f"recording {topic} " in text for topic in RECORDED):
                return
            assert self.proc.poll() is None, f"the recorder exited:\n{text[-3000:]}"
            time.sleep(0.1)
        raise AssertionError(f"the recorder never subscribed every topic:\n{self.log.read_text()}")

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 15.0) -> int:
        """``sig`` (SIGINT: as Ctrl-C), SIGKILL when it does not stop in time; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


async def _wait_page(browser: Chromium, page: str, expression: str, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await browser.evaluate(page, expression):
            return
        await asyncio.sleep(0.05)
    state = await browser.evaluate(page, "JSON.stringify(window.cityarBridge || null)")
    raise AssertionError(f"page never satisfied {expression!r}; page state: {state}")


async def _be_the_phone(browser: Chromium, bridge: BridgeProcess, phone: SimulatedPhone):
    """Open the page with the phone's first readings and fix, start it, and play the sensors
    from the moment its camera sends the first frame; returns the play and the page's counts."""
    await browser.connect()
    page = await browser.new_page()
    await browser.call(
        "Browser.grantPermissions",
        {"origin": bridge.base_url, "permissions": ["sensors", "geolocation", "videoCapture"]},
    )
    first = phone.readings(0.0, 0.0)
    still = {"quaternion": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    zero = {"xyz": {"x": 0.0, "y": 0.0, "z": 0.0}}
    await override_sensors(
        browser,
        page,
        {
            **first,
            "linear-acceleration": zero,
            "gravity": first["accelerometer"],
            "absolute-orientation": still,
            "relative-orientation": still,
        },
    )
    await browser.call("Emulation.setGeolocationOverride", phone.fix_override(0), session=page)
    size = f"{phone.width}x{phone.height}"
    url = bridge.url("/") + f"&size={size}&fps={phone.fps:g}&hz=60&api=generic"
    await browser.call("Page.navigate", {"url": url}, session=page)
    await _wait_page(browser, page, "document.readyState === 'complete'")
    await browser.evaluate(page, "document.getElementById('start').click()", user_gesture=True)
    await _wait_page(browser, page, "(window.cityarBridge.sent.camera || 0) >= 1")
    play = await play_sensors(browser, page, phone)
    await asyncio.sleep(0.3)  # what the page sent last is on its way
    status = await browser.evaluate(page, "window.cityarBridge")
    return play, status


def _read_bag(bag: Path) -> dict[str, list]:
    """Messages by topic: (stamp ns, message)."""
    got: dict[str, list] = {topic: [] for topic in RECORDED}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            got[conn.topic].append((stamp_ns(msg), msg))
    return got


def _gyro_on_clip(imus: list, play: SensorPlay) -> tuple[np.ndarray, np.ndarray]:
    """The recorded gyroscope while the sensors played: stamps on the clip's clock (s) and
    rates (N×3, rad/s in phone_imu)."""
    inside = [(s, m) for s, m in imus if play.first_ns <= s < play.end_ns]
    t_s = np.array([(s - play.clip_start_ns) * 1e-9 for s, _ in inside])
    rates = np.array(
        [[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for _, m in inside]
    )
    return t_s, rates


def _rate_hz(stamps_ns: list[int], play: SensorPlay) -> float:
    return sum(play.first_ns <= s < play.end_ns for s in stamps_ns) / play.duration_s


@pytest.mark.timeout(240)
def test_a_browser_phone_recorded_and_replayed_gives_augmented_frames_and_door_fixes(
    tmp_path: Path, ros_env: dict[str, str], lod4_db: Path
) -> None:
    t_start = time.monotonic()
    # The bridge gets the simulated phone's calibration; it and the recorder start while the
    # simulator renders.
    camera = nexus5_camera(WIDTH, HEIGHT)
    calibration = tmp_path / "camera.yaml"
    calibration.write_text(calibration_yaml(camera.k, camera.dist, WIDTH, HEIGHT))
    sim = tmp_path / "sim"
    simulator = _simulator(lod4_db, sim)
    recording = tmp_path / "recording"
    recorder = Recorder(ros_env, recording, tmp_path / "record.log")
    bridge = None
    browser = None
    try:
        bridge = BridgeProcess(ros_env, tmp_path / "config", "--camera-info", str(calibration))
        recorder.wait_subscribed(timeout_s=20.0)
        _, sim_err = simulator.communicate(timeout=120)
        assert simulator.returncode == 0, sim_err[-3000:]
        phone = simulated_phone(sim, lod4_db, DURATION_S, SEED)
        assert np.allclose(phone.camera_k, camera.k) and (phone.width, phone.height) == (
            WIDTH,
            HEIGHT,
        )
        clip = tmp_path / "phone.y4m"
        phone.write_clip(clip)
        t_simulated = time.monotonic()
        browser = Chromium(tmp_path / "chromium", clip)

        async def session():
            try:
                return await asyncio.wait_for(_be_the_phone(browser, bridge, phone), 60)
            finally:
                await browser.close()

        play, status = asyncio.run(session())
    finally:
        if simulator.poll() is None:
            simulator.kill()
            simulator.wait()
        if browser is not None:
            browser.stop()
        recorder_exit = recorder.stop(signal.SIGINT)
        bridge_exit = bridge.stop() if bridge is not None else None
    t_streamed = time.monotonic()
    assert recorder_exit == 0, recorder.log.read_text()[-3000:]
    assert bridge_exit == 0, "".join(bridge.lines)[-3000:]
    assert "Magnetometer" in status["sources"], status["notes"]
    assert play.fixes == len(phone.fix_t_s)

    # The bag holds the four sensor streams at the rates the phone's browser gives them.
    bag = _read_bag(recording)
    rates = {t: _rate_hz([s for s, _ in bag[t]], play) for t in RECORDED}
    print(f"played {play.ticks / play.duration_s:.1f} Hz for {play.duration_s:.1f} s; bag rates "
          + ", ".join(f"{t} {r:.1f} Hz" for t, r in rates.items()))  # fmt: skip
    played_hz = play.ticks / play.duration_s
    assert played_hz >= 20.0, "the test could not drive the browser's sensors"
    # Chromium fires a reading per new value and coalesces those that come too close.
    assert 0.6 * played_hz <= rates[topics.IMU_RAW] <= 1.1 * played_hz, rates
    assert 6.0 <= rates[topics.MAG] <= 11.0, rates  # Chromium's Magnetometer: 10 Hz at most
    assert 6.0 <= rates[topics.CAMERA_IMAGE_COMPRESSED] <= 11.0, rates
    assert len(bag[topics.FIX]) >= len(phone.fix_t_s) - 1, bag[topics.FIX]
    infos = {s: m for s, m in bag[topics.CAMERA_INFO]}
    _, image = bag[topics.CAMERA_IMAGE_COMPRESSED][-1]
    info = infos[stamp_ns(image)]
    assert np.allclose(np.reshape(info.k, (3, 3)), phone.camera_k)
    # The rotation the browser's gyroscope carried is the simulated phone's (each recorded
    # rate held until the next sample).
    gyro_t_s, gyro_radps = _gyro_on_clip(bag[topics.IMU_RAW], play)
    turned_rad = (gyro_radps[:-1] * np.diff(gyro_t_s)[:, None]).sum(axis=0)
    inside = (phone.imu_t_s >= gyro_t_s[0]) & (phone.imu_t_s < gyro_t_s[-1])
    truth_rad = phone.gyro_radps[inside].sum(axis=0) * np.diff(phone.imu_t_s).mean()
    print(f"gyro integral (rad): browser {turned_rad.round(3)}, simulated {truth_rad.round(3)}")
    assert np.linalg.norm(turned_rad - truth_rad) < 0.02 + 0.1 * np.linalg.norm(truth_rad)

    # In step: a streamed frame shows the phone where its gyroscope says it is at the frame's
    # stamp. Lag of each stream = its stamps (on the clip's clock) minus what it shows.
    imu_lag_s = phone.gyro_lag_s(gyro_t_s, gyro_radps)
    frame_lags_s = []
    for s, msg in bag[topics.CAMERA_IMAGE_COMPRESSED]:
        frame = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
        shows_s = phone.frame_index(frame) / phone.fps
        # Before 2 s the phone stands or barely moves: frames alike, their time ambiguous.
        if shows_s >= 2.0:
            frame_lags_s.append((s - play.clip_start_ns) * 1e-9 - shows_s)
    camera_lag_s = float(np.median(frame_lags_s))
    print(
        f"lag of the stamps: IMU {imu_lag_s:+.3f} s, camera {camera_lag_s:+.3f} s (frames p5 "
        f"{np.percentile(frame_lags_s, 5):+.3f} s, p95 {np.percentile(frame_lags_s, 95):+.3f} s)"
    )
    # Within half a frame period of each other (camera_time_offset 0 in the graph holds).
    assert abs(camera_lag_s - imu_lag_s) < 0.05, (camera_lag_s, imu_lag_s)

    # Replayed through the graph as a user replays their recording.
    out = tmp_path / "demo"
    demo = _demo(recording, out, ros_env, timeout_s=150.0)
    t_replayed = time.monotonic()
    print(
        f"wall: simulate (bridge, recorder up) {t_simulated - t_start:.1f} s, "
        f"stream {t_streamed - t_simulated:.1f} s, replay {t_replayed - t_streamed:.1f} s"
    )
    assert demo.returncode == 0, demo.stderr[-4000:]
    assert "no ground truth in the bag: errors not scored" in demo.stdout, demo.stdout
    scores = json.loads((out / "scores.json").read_text())
    print("scores:", json.dumps({k: scores[k] for k in ("fixes", "augmented", "first_fix_s")}))
    assert scores["ground_truth"] is False and scores["launch_exit_code"] == 0, scores
    for topic in STREAMS:
        assert scores["inputs"][topic]["in_bag"] > 0, scores["inputs"]
    assert (out / "demo.rrd").stat().st_size > 0 and (out / "augmented.png").exists()
    assert scores["augmented"]["n"] > 0 and scores["fused_coverage"] > 0, scores
    report = (out / "report.md").read_text()
    assert "No ground truth in the bag: errors not scored" in report, report
    augmented = re.search(r"\| camera frames augmented \(logged to the \.rrd\) \| (\d+) %", report)
    assert augmented and int(augmented[1]) > 0, report
    # The frames show the door where the sensors put the phone: the graph fixes on it.
    fixes = re.search(r"\| absolute-pose fixes \(door PnP\) \| (\d+) of (\d+) door runs", report)
    assert fixes and int(fixes[1]) >= 1, report
    assert scores["fixes"]["residual_px_median"] < 1.0, scores["fixes"]
