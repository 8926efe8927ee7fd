"""Hostile inputs for the fuzz bench and the default suite's fuzz tests (hypothesis strategies),
and one check per target that says what an input did: ``"ok"``, ``"clean"`` (the target's own
error type, the documented refusal) or raises what it must never raise.

Targets:

- ``importer``: a data/ CityGML sample mutated (byte flips, truncation, cuts and copies, tag,
  attribute and coordinate mutations) and imported into a city database that already exists
  (appended, or ``replace``): success or CityImportError, and after a CityImportError the
  database is byte-identical;
- ``bridge``: the bridge's message parser (bridge_protocol) on arbitrary JSON, text and bytes:
  samples or TrackerError;
- ``validation``: cityar_ros.input_validation / message_validation on arbitrary messages (NaN,
  inf, huge sizes, odd encodings, mutated image headers, stamps): a reason or None, never an
  exception.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[2]
# Small samples: an import takes tens of ms, so a bounded run tries hundreds of mutations.
CITYGML_SAMPLES = (
    REPO / "data" / "citygml" / "Building_LOD2-EPSG25832.gml",
    REPO / "data" / "citygml" / "Building_LOD3-EPSG25832.gml",
    REPO / "data" / "citygml" / "Building_and_garage_LOD2-EPSG25832.gml",
    REPO / "data" / "citygml" / "BridgeAndBuilding.gml",
    REPO / "data" / "citygml3" / "Building_CityGML3.0_LOD2_with_several_attributes.gml",
)
_TAG = re.compile(rb"<(/?)([A-Za-z_][\w.\-]*:)?([A-Za-z_][\w.\-]*)")
_ATTRIBUTE = re.compile(rb'([\w:]+)="([^"]*)"')
_NUMBER = re.compile(rb"-?\d+\.\d+(?:[eE][-+]?\d+)?")
_ODD_NUMBERS = [
    b"NaN",
    b"inf",
    b"-inf",
    b"1e999",
    b"-1e308",
    b"",
    b"0x10",
    b"1,5",
    b"--1",
    b"9" * 400,
]
_ODD_TEXT = [
    b"",
    b"\x00",
    b"&amp;",
    b"&undefined;",
    b"]]>",
    b"<!--",
    "\u202e\U0001f3e0".encode(),
    b"EPSG:999999",
    b"urn:ogc:def:crs:EPSG::4326",
    b"A" * 5000,
]


# ---- importer --------------------------------------------------------------------------------


@st.composite
def mutated_citygml(draw: st.DrawFn, samples: tuple[Path, ...] = CITYGML_SAMPLES) -> bytes:
    """One sample with 1-4 mutations, prefixed by the sample's index (one byte: the database it
    goes into, :func:`sample_of`)."""
    index = draw(st.integers(0, len(samples) - 1))
    data = bytearray(samples[index].read_bytes())
    for _ in range(draw(st.integers(1, 4))):
        data = bytearray(draw(_mutation(bytes(data))))
    return bytes([index]) + bytes(data)


def sample_of(example: bytes, samples: tuple[Path, ...] = CITYGML_SAMPLES) -> tuple[Path, bytes]:
    """(the sample a :func:`mutated_citygml` example came from, the mutated file's bytes)."""
    return samples[example[0]], example[1:]


def _mutation(data: bytes) -> st.SearchStrategy[bytes]:
    if not data:
        return st.just(data)
    n = len(data)
    position = st.integers(0, n - 1)

    def flip(args: tuple[int, int]) -> bytes:
        i, bit = args
        out = bytearray(data)
        out[i % n] ^= 1 << bit
        return bytes(out)

    def cut(args: tuple[int, int]) -> bytes:
        i, length = args
        return data[:i] + data[i + length :]

    def copy(args: tuple[int, int, int]) -> bytes:
        i, length, at = args
        return data[:at] + data[i : i + length] + data[at:]

    def matches(pattern: re.Pattern[bytes]) -> list[re.Match[bytes]]:
        return list(pattern.finditer(data[: 1 << 16]))

    def replace_match(pattern: re.Pattern[bytes], group: int, values: st.SearchStrategy):
        found = matches(pattern)
        if not found:
            return st.just(data)
        return st.tuples(st.sampled_from(found), values).map(
            lambda mv: data[: mv[0].start(group)] + mv[1] + data[mv[0].end(group) :]
        )

    tag_names = sorted({m.group(3) for m in matches(_TAG)}) or [b"x"]
    return st.one_of(
        st.tuples(position, st.integers(0, 7)).map(flip),
        position.map(lambda i: data[:i]),
        st.tuples(position, st.integers(1, 400)).map(cut),
        st.tuples(position, st.integers(1, 2000), position).map(copy),
        replace_match(_TAG, 3, st.sampled_from(tag_names) | st.binary(max_size=6)),
        replace_match(_ATTRIBUTE, 2, st.sampled_from(_ODD_TEXT) | st.binary(max_size=12)),
        replace_match(_NUMBER, 0, st.sampled_from(_ODD_NUMBERS)),
    )


@dataclass
class ImportTarget:
    """Existing databases, one per sample, each the sample imported as it is."""

    workdir: Path
    base: dict[Path, Path]

    @classmethod
    def build(cls, workdir: Path, samples: tuple[Path, ...] = CITYGML_SAMPLES) -> ImportTarget:
        from cityar_import.importer import import_files

        base = {}
        for sample in samples:
            db = workdir / f"base-{sample.stem}.sqlite"
            import_files([sample], db, progress=False, worker=False)
            base[sample] = db
        return cls(workdir, base)

    def check(
        self, example: bytes, replace: bool, samples: tuple[Path, ...] = CITYGML_SAMPLES
    ) -> str:
        """Import the mutated file (drawn from ``samples``) into a copy of its sample's
        database."""
        from cityar_import.errors import CityImportError
        from cityar_import.importer import import_files

        sample, data = sample_of(example, samples)
        source = self.workdir / f"mutated{sample.suffix}"
        source.write_bytes(data)
        db = self.workdir / "target.sqlite"
        shutil.copyfile(self.base[sample], db)
        before = _sha256(db)
        try:
            import_files([source], db, replace=replace, progress=False, worker=False)
        except CityImportError:
            failed = True
        else:
            failed = False
        if failed and _sha256(db) != before:
            raise AssertionError("a failed import changed the existing database")
        leftovers = [p.name for p in self.workdir.glob(".target.sqlite.*")]
        if leftovers:
            raise AssertionError(f"the import left {leftovers} beside the database")
        return "clean" if failed else "ok"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ---- bridge parser ---------------------------------------------------------------------------

_json_leaves = (
    st.none()
    | st.booleans()
    | st.floats()
    | st.integers()
    | st.sampled_from([10**400, -(10**400), 2**63, 1e308, -0.0])
    | st.text(max_size=8)
)
json_values = st.recursive(
    _json_leaves,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=12,
)
_KINDS = ["motion", "accel", "gyro", "mag", "quat", "orient", "fix", "hello", "warp"]
_FIELDS = ["t", "v", "acc", "rot", "q", "abs", "a", "b", "g", "lat", "lon", "alt", "acc", "ua"]
_SENSORLOGGER = ["gyroscope", "totalacceleration", "gravity", "accelerometer", "magnetometer"]
_SENSORLOGGER += ["location", "camera", "battery"]


@st.composite
def bridge_text(draw: st.DrawFn) -> str:
    """A text frame: a protocol message with fuzzed fields, raw JSON, or arbitrary text."""
    message = {"type": draw(st.sampled_from(_KINDS)), "t": 1_765_000_000_000.0}
    for key in draw(st.lists(st.sampled_from(_FIELDS), max_size=5)):
        message[key] = draw(json_values)
    encoded = json.dumps(message)
    return draw(
        st.sampled_from([encoded])
        | st.builds(json.dumps, json_values)
        | st.text(max_size=40)
        | st.sampled_from(["1" * 5000, "[" * 5000, '{"type": "mag", "t": ' + "9" * 5000 + "}"])
    )


def small_jpeg() -> bytes:
    ok, data = cv2.imencode(".jpg", np.full((16, 16, 3), 100, np.uint8))
    if not ok:
        raise RuntimeError("OpenCV could not encode a JPEG")
    return data.tobytes()


@st.composite
def bridge_binary(draw: st.DrawFn) -> bytes:
    """A binary frame: the CJPG header with any time and a real JPEG mutated, or any bytes."""
    jpeg = bytearray(small_jpeg())
    for _ in range(draw(st.integers(0, 3))):
        i = draw(st.integers(0, len(jpeg) - 1))
        jpeg[i] = draw(st.integers(0, 255))
    jpeg = bytes(jpeg[: draw(st.integers(0, len(jpeg)))])
    phone_ms = draw(st.floats() | st.just(1_765_000_000_000.0))
    framed = b"CJPG" + np.array([phone_ms], "<f8").tobytes() + jpeg
    return draw(
        st.just(framed)
        | st.binary(max_size=64)
        | st.just(b"CJPG" + bytes(draw(st.binary(max_size=40))))
    )


@st.composite
def sensorlogger_body(draw: st.DrawFn) -> bytes:
    """A Sensor Logger push: entries with fuzzed names, times and values, or any bytes."""
    entries = [
        {
            "name": draw(st.sampled_from(_SENSORLOGGER)),
            "time": draw(st.integers() | st.just(1_765_000_000_000_000_000) | json_values),
            "values": draw(
                json_values | st.fixed_dictionaries({}, optional={k: json_values for k in "xyz"})
            ),
        }
        for _ in range(draw(st.integers(0, 4)))
    ]
    body = json.dumps({"deviceId": draw(json_values), "payload": entries}).encode()
    return draw(st.just(body) | st.binary(max_size=40))


def check_bridge(kind: str, data: str | bytes) -> str:
    """Feed one message to a fresh session; "clean" for the protocol's TrackerError."""
    from cityar_tracker.bridge.bridge_protocol import (
        BrowserSession,
        SensorLoggerSession,
        parse_sensorlogger_body,
    )
    from cityar_tracker.errors import TrackerError

    recv_ns = 1_765_000_000_003_000_000
    try:
        if kind == "text":
            samples = BrowserSession().handle_text(data, recv_ns)
        elif kind == "binary":
            samples = BrowserSession().handle_binary(data, recv_ns)
        else:
            _device, payload = parse_sensorlogger_body(data)
            samples = SensorLoggerSession().handle_payload(payload, recv_ns)
    except TrackerError:
        return "clean"
    for sample in samples:
        values = [v for v in vars(sample).values() if isinstance(v, float | tuple)]
        flat = [x for v in values for x in (v if isinstance(v, tuple) else (v,))]
        # NaN is NavSatFix's "unknown" altitude / accuracy; inf is never a measurement.
        if any(isinstance(x, float) and math.isinf(x) for x in flat):
            raise AssertionError(f"a sample carries inf: {sample}")
    return "ok"


# ---- validation layer ------------------------------------------------------------------------

_any_float = st.floats() | st.sampled_from([1e308, -1e308, 5e-324, math.nan, math.inf])
_uint32 = st.integers(0, 2**32 - 1)


@st.composite
def validation_case(draw: st.DrawFn) -> tuple[str, tuple]:
    """(check name, its arguments) for one check of the validation layer."""
    jpeg = bytearray(small_jpeg())
    for _ in range(draw(st.integers(0, 4))):
        jpeg[draw(st.integers(0, len(jpeg) - 1))] = draw(st.integers(0, 255))
    image = draw(
        st.just(bytes(jpeg[: draw(st.integers(0, len(jpeg)))]))
        | st.binary(max_size=48).map(lambda b: b"\x89PNG\r\n\x1a\n" + b)
        | st.binary(max_size=48).map(lambda b: b"\xff\xd8" + b)
        | st.binary(max_size=32)
    )
    fmt = draw(
        st.sampled_from(["jpeg", "png", "JPG", "rgb8; jpeg compressed bgr8", "", "bmp"])
        | st.text(max_size=12)
    )
    encoding = draw(
        st.sampled_from(["rgb8", "bgr8", "mono8", "rgba8", "16UC1", ""]) | st.text(max_size=6)
    )
    return draw(
        st.sampled_from(
            [
                (
                    "pose",
                    (
                        draw(st.lists(_any_float, max_size=4)),
                        draw(st.lists(_any_float, max_size=5)),
                        draw(st.none() | st.lists(_any_float, max_size=40)),
                    ),
                ),
                ("fix", (draw(_any_float), draw(_any_float))),
                (
                    "camera_info",
                    (
                        draw(st.lists(_any_float, max_size=10)),
                        draw(_uint32),
                        draw(_uint32),
                        draw(st.lists(_any_float, max_size=8)),
                    ),
                ),
                (
                    "raw_image",
                    (
                        encoding,
                        draw(_uint32),
                        draw(_uint32),
                        draw(_uint32),
                        draw(st.integers(0, 2**40)),
                    ),
                ),
                ("compressed_message", (fmt, image, draw(st.none() | st.tuples(_uint32, _uint32)))),
                (
                    "raw_message",
                    (
                        encoding,
                        draw(_uint32),
                        draw(_uint32),
                        draw(_uint32),
                        draw(st.binary(max_size=64)),
                    ),
                ),
                (
                    "pose_message",
                    (
                        draw(st.lists(_any_float, min_size=7, max_size=7)),
                        draw(st.lists(_any_float, min_size=36, max_size=36)),
                        draw(st.text(max_size=6)),
                    ),
                ),
                (
                    "stamps",
                    (
                        draw(
                            st.lists(
                                st.tuples(
                                    st.sampled_from("abc"),
                                    st.integers(-(2**63), 2**63 - 1),
                                    st.integers(0, 2**63 - 1),
                                ),
                                max_size=12,
                            )
                        ),
                    ),
                ),
            ]
        )
    )


def check_validation(name: str, args: tuple) -> str:
    """Run one check on real sensor_msgs / geometry_msgs messages where it takes messages;
    "ok" for any verdict (the layer never raises)."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import CompressedImage, Image

    from cityar_ros import input_validation as iv
    from cityar_ros import message_validation as mv

    if name == "pose":
        iv.pose_problem(*args)
    elif name == "fix":
        iv.fix_problem(*args)
    elif name == "camera_info":
        iv.camera_info_problem(*args)
    elif name == "raw_image":
        iv.raw_image_problem(*args)
    elif name == "compressed_message":
        fmt, data, size = args
        msg = CompressedImage(format=fmt, data=data)
        mv.image_problem(mv.COMPRESSED, msg, size)
        iv.image_header(data)
    elif name == "raw_message":
        encoding, width, height, step, data = args
        msg = Image(encoding=encoding, width=width, height=height, step=step, data=data)
        mv.image_problem(mv.RAW, msg, (width, height))
    elif name == "pose_message":
        values, covariance, frame = args
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = frame
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        p.x, p.y, p.z, o.x, o.y, o.z, o.w = values
        msg.pose.covariance = covariance
        mv.pose_message_problem(msg, "map")
    elif name == "stamps":
        guard = iv.InputGuard()
        for stream, stamp_ns, clock_ns in args[0]:
            guard.accept(stream, None, stamp_ns, clock_ns)
        iv.diagnostic_status(guard)
    else:
        raise ValueError(f"no validation check {name!r}")
    return "ok"
