# All doors found in one image (stamp and frame_id of that image, frame camera_optical).
std_msgs/Header header
cityar_msgs/DoorDetection[] doors
# Wall-clock time the detector took for this image (ms).
float32 detect_ms
