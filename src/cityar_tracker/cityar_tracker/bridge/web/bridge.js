// CityAR phone bridge page: streams the phone's sensors and camera to the bridge over a
// WebSocket. Protocol v1 (bridge_protocol.py): JSON text frames with the phone's epoch time
// `t` in ms; camera frames as binary "CJPG" + float64 LE time (ms) + JPEG.
"use strict";

(() => {
  const params = new URLSearchParams(location.search);
  const token = params.get("token") || "";
  const api = params.get("api") || "auto"; // auto | generic | motion
  const $ = (id) => document.getElementById(id);
  for (const key of ["size", "fps", "hz"]) {
    const wanted = params.get(key);
    if (wanted) {
      const select = $(key);
      if (![...select.options].some((o) => o.value === wanted)) select.add(new Option(wanted));
      select.value = wanted;
    }
  }

  // Visible to a test driver through the DevTools protocol.
  const status = (window.cityarBridge = {
    state: "not started",
    sent: {},
    accepted: {},
    dropped: {},
    notes: [],
    sources: [],
  });
  const window_counts = {};
  const rates = {};
  let ws = null;
  let started = false;
  let sourcesStarted = false;
  let lastGenericAccel = -Infinity;

  const phoneMs = (domTimestamp) => performance.timeOrigin + domTimestamp;

  function note(text) {
    status.notes.push(text);
    const li = document.createElement("li");
    li.textContent = text;
    $("notes").appendChild(li);
  }

  function setState(state) {
    status.state = state;
    const el = $("state");
    el.textContent = state;
    el.className = state;
  }

  function send(stream, payload) {
    if (!ws || ws.readyState !== WebSocket.OPEN) return false;
    ws.send(payload);
    status.sent[stream] = (status.sent[stream] || 0) + 1;
    window_counts[stream] = (window_counts[stream] || 0) + 1;
    return true;
  }

  const sendJson = (stream, obj) => send(stream, JSON.stringify(obj));
  const xyz = (r) => [r.x, r.y, r.z];

  function connect() {
    const url = `wss://${location.host}/ws?token=${encodeURIComponent(token)}`;
    setState("connecting");
    ws = new WebSocket(url);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => {
      setState("open");
      ws.send(JSON.stringify({ type: "hello", v: 1, ua: navigator.userAgent }));
      // Sources start once the link is up: a first reading sent into a closed socket is lost,
      // and a still phone may not produce a second one for a long time.
      if (!sourcesStarted) startSources();
    };
    ws.onmessage = (event) => {
      if (typeof event.data !== "string") return;
      const msg = JSON.parse(event.data);
      if (msg.type === "stats") {
        status.accepted = msg.samples;
        status.dropped = msg.dropped;
      }
    };
    ws.onerror = () => setState("error");
    ws.onclose = (event) => {
      setState("closed");
      // 1008 (policy) and 1009 (too big) would repeat: stay closed, say why.
      if (event.code === 1008 || event.code === 1009) {
        note(`bridge closed the connection: ${event.code} ${event.reason}`);
      } else if (started) {
        setTimeout(connect, 2000);
      }
    };
  }

  function startGeneric(hz) {
    // Generic Sensor API: device axes, m/s² (+g at rest), rad/s, µT; timestamps in DOM time.
    const made = {};
    const make = (name, stream, options, onReading) => {
      if (!(name in window)) {
        note(`${name}: not in this browser`);
        return;
      }
      try {
        const sensor = new window[name](options);
        sensor.addEventListener("reading", () => onReading(sensor));
        sensor.addEventListener("error", (e) => note(`${name}: ${e.error.name} ${e.error.message}`));
        sensor.start();
        made[stream] = sensor;
        status.sources.push(name);
      } catch (err) {
        note(`${name}: ${err.name} ${err.message}`);
      }
    };
    const opts = { frequency: hz, referenceFrame: "device" };
    make("Gyroscope", "gyro", opts, (s) =>
      sendJson("gyro", { type: "gyro", t: phoneMs(s.timestamp), v: xyz(s) }));
    make("Accelerometer", "accel", opts, (s) => {
      lastGenericAccel = performance.now();
      sendJson("accel", { type: "accel", t: phoneMs(s.timestamp), v: xyz(s) });
    });
    make("Magnetometer", "mag", { frequency: Math.min(hz, 50), referenceFrame: "device" }, (s) =>
      sendJson("mag", { type: "mag", t: phoneMs(s.timestamp), v: xyz(s) }));
    make("AbsoluteOrientationSensor", "quat", { frequency: Math.min(hz, 60),
      referenceFrame: "device" }, (s) =>
      sendJson("quat", { type: "quat", t: phoneMs(s.timestamp), q: Array.from(s.quaternion) }));
    return made;
  }

  function startEvents() {
    // DeviceMotion: accelerationIncludingGravity m/s², rotationRate deg/s (alpha x, beta y,
    // gamma z); the bridge converts, and ignores it while a generic Accelerometer streams.
    addEventListener("devicemotion", (e) => {
      // The generic Accelerometer already streams the same data, at the asked-for rate.
      if (performance.now() - lastGenericAccel < 1000) return;
      const a = e.accelerationIncludingGravity;
      const r = e.rotationRate;
      sendJson("motion", {
        type: "motion",
        t: phoneMs(e.timeStamp),
        acc: a && a.x !== null ? [a.x, a.y, a.z] : null,
        rot: r && r.alpha !== null ? [r.alpha, r.beta, r.gamma] : null,
      });
    });
    const orient = (absolute) => (e) => {
      if (e.alpha === null) return;
      sendJson("orient", { type: "orient", t: phoneMs(e.timeStamp), abs: absolute || e.absolute,
        a: e.alpha, b: e.beta, g: e.gamma });
    };
    if ("ondeviceorientationabsolute" in window) {
      addEventListener("deviceorientationabsolute", orient(true));
    } else {
      addEventListener("deviceorientation", orient(false));
    }
    status.sources.push("DeviceMotion", "DeviceOrientation");
  }

  function startGeolocation() {
    if (!("geolocation" in navigator)) {
      note("Geolocation: not in this browser");
      return;
    }
    navigator.geolocation.watchPosition(
      (p) => {
        const c = p.coords;
        sendJson("fix", { type: "fix", t: p.timestamp, lat: c.latitude, lon: c.longitude,
          alt: c.altitude, acc: c.accuracy, alt_acc: c.altitudeAccuracy });
      },
      (err) => note(`Geolocation: ${err.message}`),
      { enableHighAccuracy: true, maximumAge: 0 },
    );
    status.sources.push("Geolocation");
  }

  async function startCamera(width, height, fps) {
    let stream;
    try {
      stream = await navigator.mediaDevices.getUserMedia({
        audio: false,
        video: { facingMode: { ideal: "environment" }, width: { ideal: width },
          height: { ideal: height }, frameRate: { ideal: fps } },
      });
    } catch (err) {
      note(`camera: ${err.name} ${err.message}`);
      return;
    }
    const video = $("video");
    video.srcObject = stream;
    await video.play();
    const canvas = document.createElement("canvas");
    const ctx = canvas.getContext("2d");
    const period = 1000 / fps;
    let busy = false;
    status.sources.push("camera");

    // domTime: when the frame was captured (DOM time), the draw time where the browser has none.
    function capture(domTime) {
      // Skip a frame rather than queue it when the link is slower than the camera.
      if (busy || !ws || ws.readyState !== WebSocket.OPEN || ws.bufferedAmount > 1 << 20) {
        return false;
      }
      if (video.videoWidth === 0) return false;
      busy = true;
      canvas.width = video.videoWidth;
      canvas.height = video.videoHeight;
      const t = phoneMs(domTime);
      ctx.drawImage(video, 0, 0);
      canvas.toBlob(async (blob) => {
        busy = false;
        if (!blob) return;
        const jpeg = new Uint8Array(await blob.arrayBuffer());
        const frame = new Uint8Array(12 + jpeg.length);
        frame.set([0x43, 0x4a, 0x50, 0x47]); // "CJPG"
        new DataView(frame.buffer).setFloat64(4, t, true);
        frame.set(jpeg, 12);
        send("camera", frame.buffer);
      }, "image/jpeg", 0.8);
      return true;
    }

    if ("requestVideoFrameCallback" in video) {
      // Encode each new camera frame as it is presented (at most `fps`), stamped with the
      // camera's capture time: no waiting on a timer that is out of step with the camera.
      // A frame is due every `period` on average, whatever the camera's own rate.
      let due = -Infinity;
      const onFrame = (now, meta) => {
        if (now >= due - 5 && capture(meta.captureTime ?? now)) {
          due = Math.max(due + period, now - period);
        }
        video.requestVideoFrameCallback(onFrame);
      };
      video.requestVideoFrameCallback(onFrame);
    } else {
      setInterval(() => capture(performance.now()), period);
    }
  }

  function showRates() {
    for (const stream of Object.keys(window_counts)) {
      rates[stream] = window_counts[stream];
      window_counts[stream] = 0;
    }
    const body = $("rates");
    body.replaceChildren();
    for (const stream of Object.keys(status.sent).sort()) {
      const row = body.insertRow();
      row.insertCell().textContent = stream;
      for (const value of [rates[stream] || 0, status.sent[stream]]) {
        const cell = row.insertCell();
        cell.className = "num";
        cell.textContent = value;
      }
    }
    const accepted = Object.entries(status.accepted).map(([k, v]) => `${k} ${v}`).join(", ");
    const dropped = Object.entries(status.dropped).map(([k, v]) => `${k} ${v}`).join(", ");
    $("dropped").textContent = `bridge accepted: ${accepted || "-"}; dropped: ${dropped || "none"}`;
    status.rates = { ...rates };
  }

  async function start() {
    if (started) return;
    started = true;
    $("start").disabled = true;
    // iOS asks for motion permission only inside the tap handler, before any await.
    const asks = [];
    for (const Event of [window.DeviceMotionEvent, window.DeviceOrientationEvent]) {
      if (Event && typeof Event.requestPermission === "function") asks.push(Event.requestPermission());
    }
    const answers = await Promise.allSettled(asks);
    if (answers.some((a) => a.status === "rejected" || a.value !== "granted")) {
      note("motion sensors: permission not granted");
    }
    connect();
  }

  function startSources() {
    sourcesStarted = true;
    const [width, height] = $("size").value.split("x").map(Number);
    const fps = Number($("fps").value);
    const hz = Number($("hz").value);
    if (api !== "motion") startGeneric(hz);
    if (api !== "generic") startEvents();
    startGeolocation();
    startCamera(width, height, fps);
  }

  if (!token) note("no pairing token in the URL: open the address the bridge printed");
  $("start").addEventListener("click", start);
  setInterval(showRates, 1000);
})();
