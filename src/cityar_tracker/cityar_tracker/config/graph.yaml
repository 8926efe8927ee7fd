# The CityAR graph: every node its own process (`cityar launch`, format in launch_config.py).
# Paths are relative to the directory the launcher runs in. `cityar demo` and `cityar eval` start
# this graph with a bag player and a recorder added.
store:
  launch: {node: cityar_store.store_node}
  ros__parameters:
    db: out/demo.sqlite
orientation:
  launch: {node: cityar_tracker.orientation_node}
  ros__parameters:
    use_mag: false            # 6D relative orientation: what the fusion tracks with
position:
  launch: {node: cityar_tracker.position_node}
  ros__parameters:
    db: out/demo.sqlite
absolute_pose:
  launch: {node: cityar_tracker.absolute_pose_node}
  ros__parameters:
    db: out/demo.sqlite
fusion:
  launch: {node: cityar_tracker.fusion_node}
  ros__parameters:
    screen_orientation: portrait
render:
  launch: {node: cityar_render.render_node}
  ros__parameters:
    rrd_path: out/live.rrd
