# The CityAR graph: every node its own process (`cityar launch`, format in launch_config.py).
# Paths are relative to the directory the launcher runs in. `cityar demo` and `cityar eval` start
# this graph with a bag player and a recorder added.
store:
  launch: {node: cityar_store.store_node}
  ros__parameters:
    db: out/demo.sqlite
    lod: -1                   # each object at its highest LOD; 0-4: up to that (cityar launch --lod N)
orientation:
  launch: {node: cityar_tracker.orientation.orientation_node}
  ros__parameters:
    use_mag: false            # 6D relative orientation: what the fusion tracks with; the
                              # magnetometer sets only its initial heading (thesis eq 2.19-2.24)
    db: out/demo.sqlite       # the place, for declination and meridian convergence
position:
  launch: {node: cityar_tracker.position.position_node}
  ros__parameters:
    db: out/demo.sqlite
absolute_pose:
  launch: {node: cityar_tracker.absolute_pose.absolute_pose_node}
  ros__parameters:
    db: out/demo.sqlite
    rate: 4.0                 # Hz: re-detect the door to correct drift (thesis 6.4 future work)
    max_position_sigma: 0.3   # m: also re-detect when the fused pose's uncertainty grows past this
    use_heading: true         # the orientation's (magnetometer) heading tells a door's two faces apart
    heading_sigma: 0.6        # rad: indoor magnetometer headings are off by up to 25 deg (thesis 5.4.2)
    edge_tracking: true       # no door in view: track the room's model edges from the fused pose
fusion:
  launch: {node: cityar_tracker.fusion.fusion_node}
  ros__parameters:
    screen_orientation: portrait
render:
  launch: {node: cityar_render.render_node}
  ros__parameters:
    rrd_path: out/live.rrd
    publish_overlay_jpeg: true  # the augmented frame on /cityar/overlay/image_raw/compressed
model_marker:                 # the selected model as latched markers for rviz2 / Foxglove
  launch: {node: cityar_render.model_marker_node}
  ros__parameters:
    reselect_distance_m: 5.0
