"""`runtime calibrate CAMERA --robot NAME`: the camera's pose in base_link from a marker board on the table.

    runtime calibrate realsense_d435 --robot panda --out calibrated.toml
    runtime calibrate my_camera.toml --robot ur5e --image photo.png --board-at 0.5,0.0

CAMERA is a shipped camera's name or a camera file (runtime/vision/camera_file.py): its intrinsics,
and the pose it is believed to have. Without `--image`, the camera's colour and depth images of
the board are rendered in simulation with the camera where its file says, so the estimate's
difference from the file's pose is its error; with `--image` (a photo from the camera, colour
only), the estimate comes from the photo, and the difference is how far the camera is from where
its file says. `--out` writes the camera file with the estimated [pose]; the camera_aruco node
takes it with `params.calibration = "FILE"` (docs/perception.md, "Calibration").
"""
from __future__ import annotations

import datetime
import math
from pathlib import Path

import typer

from agentpkg.client.cli.errors import err_console
from agentpkg.client.cli.output import console, print_json, safe_text
from agentpkg.client.cli.output_paths import check_outputs
from agentpkg.manifests.errors import ConfigError
from agentpkg.runtime.cli.app import app


def parse_board_at(text: str) -> tuple[float, float]:
    """`"0.5,0.0"` -> (0.5, 0.0): the board's centre in base_link, on the table."""
    from agentpkg.manifests.numbers import parse_float
    from agentpkg.runtime.worlds import scene

    parts = [part.strip() for part in text.split(",")]
    try:
        x, y = (parse_float(part) for part in parts)
    except ValueError:
        raise ConfigError(f"--board-at '{safe_text(text, markup=False)}': not two numbers X,Y (m, base_link)",
                          hint="e.g. --board-at 0.5,0.0, the workspace centre") from None
    (lx, ly, _), (cx, cy) = scene.TABLE_SIZE, scene.TABLE_CENTER_XY
    if not (abs(x - cx) <= lx / 2 + 1e-9 and abs(y - cy) <= ly / 2 + 1e-9):
        raise ConfigError(f"--board-at {x:g},{y:g}: off the table (x {cx - lx / 2:g} to {cx + lx / 2:g}, "
                          f"y {cy - ly / 2:g} to {cy + ly / 2:g} m in base_link)")
    return x, y


def read_photo(path: Path, camera):
    """The photo as RGB uint8 [H, W, 3], the camera's size, or a ConfigError."""
    import cv2

    if not path.is_file():
        raise ConfigError(f"--image {path}: no such file")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ConfigError(f"--image {path}: not an image OpenCV can read (PNG, JPEG, ...)")
    if image.shape[:2] != (camera.height, camera.width):
        raise ConfigError(f"--image {path}: {image.shape[1]} x {image.shape[0]} pixels, but the camera "
                          f"'{camera.name}' takes {camera.width} x {camera.height}",
                          hint="Give a photo from this camera at the resolution its file's [intrinsics] describe.")
    return image[:, :, ::-1]


@app.command("calibrate")
def calibrate(
    camera: str = typer.Argument(..., help="the camera's name or camera file (its intrinsics and believed pose)"),
    robot: str = typer.Option(..., "--robot", help="the robot (a name or a robot.toml): base_link's frame"),
    out: Path | None = typer.Option(None, "--out", help="write the camera file with the estimated pose here"),
    board_at: str = typer.Option("0.5,0.0", "--board-at", help="the board's centre on the table, X,Y in base_link (m)"),
    image: Path | None = typer.Option(None, "--image", help="a photo of the board from the camera (default: "
                                                            "render it in simulation)"),
    json_out: bool = typer.Option(False, "--json", help="print the estimate as JSON"),
) -> None:
    """Estimate the camera's pose in base_link from a marker board lying on the table."""
    outputs = check_outputs({"--out": out}, inputs=[image, Path(camera) if camera.endswith(".toml") else None])
    centre = parse_board_at(board_at)
    from agentpkg.manifests.package_io.files import write_atomic
    from agentpkg.runtime.robots.lookup import get_robot
    from agentpkg.runtime.vision import calibrate as cal
    from agentpkg.runtime.vision.camera_file import load_camera

    believed = load_camera(camera)
    model = get_robot(robot)
    board = cal.Board(centre)
    if image is not None:
        rgb, depth = read_photo(image, believed), None
    else:
        from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
        from agentpkg.runtime.vision.render import CameraRig

        rig = CameraRig(model, WorkspaceSpec().cube_size, believed)  # the cubes are out of sight
        try:
            rgb, depth = cal.render_board(rig, model, board)
        finally:
            rig.close()
    found = cal.estimate(believed, rgb, depth, board)
    result = cal.calibrated(believed, found)
    mm, deg = found.error(believed)
    facts = {"camera": believed.name, "source": believed.source, "robot": model.name, "board_centre": list(centre),
             "markers": found.markers, "reprojection_px": round(found.reprojection_px, 3),
             "method": "depth plane and corner rays" if depth is not None else "planar PnP",
             "position": list(result.spec.pose.position), "look_at": list(result.spec.pose.look_at),
             "up": list(result.spec.pose.up), "from": "photo" if image is not None else "rendered",
             "difference_mm": round(mm, 3), "difference_deg": round(deg, 4), "written": str(out) if out else None}
    if out is not None:
        outputs.create_folders(lambda text: err_console.print(safe_text(text)))
        date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        note = (f"Calibrated by `runtime calibrate` on {date}: {believed.name}'s pose in {model.name}'s base_link from "
                f"the board at {centre[0]:g}, {centre[1]:g}\n({len(found.markers)} markers, "
                f"{found.reprojection_px:.2f} px RMS, {facts['method']}; {mm:.1f} mm and {deg:.2f} deg from {believed.source})."
                f"\nA camera_aruco node takes its [pose] with params.calibration = \"{out}\".")
        write_atomic(out, cal.camera_file_text(result, note).encode())
    if json_out:
        print_json(facts)
        return
    versus = "error against the pose in" if image is None else "difference from the pose in"
    lines = [f"board: {len(found.markers)} of {cal.COLUMNS * cal.ROWS} markers seen at {centre[0]:g}, {centre[1]:g} "
             f"({facts['method']}, reprojection {found.reprojection_px:.2f} px RMS)",
             f"estimated pose in base_link: position {_xyz(result.spec.pose.position)} m, looking at "
             f"{_xyz(result.spec.pose.look_at)}",
             f"{versus} {camera}: {mm:.1f} mm, {deg:.2f}°"]
    if out is not None:
        lines.append(f"written: {out} (a camera_aruco node takes it with params.calibration = \"{out}\")")
    for line in lines:
        console.print(safe_text(line), soft_wrap=True)


def _xyz(values) -> str:
    return "[" + ", ".join(f"{v:.4f}" if math.isfinite(v) else str(v) for v in values) + "]"
