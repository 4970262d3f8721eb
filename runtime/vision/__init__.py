"""Vision in the runtime: a camera as a data file, ArUco-tagged cubes, rendering, and marker detection.

- `camera_file`: a camera description (`runtime/vision/cameras/<name>.toml`, or a path): its
  intrinsics (as ROS's CameraInfo gives them), its mounting pose in `base_link` and its rate,
  validated like every file from outside;
- `markers`: the tags on the cubes (ArUco DICT_4X4_50, one id per cube face, 40 mm on a 50 mm
  face) and the textured cube mesh the renderer draws;
- `render`: `CameraRig`, a picture-only PyBullet client in the physics world's pose that renders the
  camera's colour and depth images on the CPU;
- `detect`: OpenCV's ArUco detector and square-marker pose solver, fused with depth, -> cube centres
  in `base_link` (the `camera_aruco` node, runtime/tasks/stacking/camera_aruco.py, runs it).
"""
