# One door found in a camera image, optionally matched to a model door.
# Corners are pixels of the input image (u right, v down, OpenCV convention; z unused = 0),
# ordered top-left, top-right, bottom-right, bottom-left as seen in the image.
geometry_msgs/Point32[4] corners_px
# Detector confidence in [0, 1].
float32 score
# gml:id of the associated model door; empty when not associated.
string door_id
