"""Independent reference for the simulation crate's camera conventions (SPEC §1).

Renders small spheres at known world points with the Python `mujoco` package (same MuJoCo release as the
Rust crate, 3.17.0) and records where MuJoCo's own renderer draws them: the centroid of each sphere's
pixels in a segmentation render, in OpenCV pixel coordinates (pixel centres at integers). The Rust test
`tests/camera.rs` projects the same points with `T_wc = T_mujoco · diag(1, −1, −1, 1)` and the crate's
intrinsics and must land within half a pixel.

Run by hand:  MUJOCO_GL=egl python3 tools/sim/camera_fixture.py
(needs `pip install mujoco==3.17.0 numpy`); writes crates/sim/tests/fixtures/camera_projection.json.
"""

import json
import os

import mujoco
import numpy as np

WIDTH, HEIGHT, FOVY = 320, 240, 65.0
POINTS = [
    [0.70, 0.00, 0.75],
    [0.55, 0.20, 0.78],
    [0.90, -0.25, 0.80],
    [0.60, -0.10, 0.95],
    [1.00, 0.30, 0.76],
]
# A camera posed with xyaxes (not a quaternion), looking down at the points from behind and above.
XYAXES = "0.1 -0.995 0 0.62 0.062 0.78"
CAM_POS = "0.15 0.05 1.3"


def scene_xml() -> str:
    spheres = "\n".join(
        f'<geom name="p{i}" type="sphere" size="0.015" pos="{p[0]} {p[1]} {p[2]}" rgba="1 0 0 1"/>'
        for i, p in enumerate(POINTS)
    )
    return f"""<mujoco>
<visual><global offwidth="{WIDTH}" offheight="{HEIGHT}"/><quality shadowsize="0" offsamples="0"/></visual>
<worldbody>
<light pos="0 0 3" dir="0 0 -1" directional="true"/>
<camera name="head" pos="{CAM_POS}" xyaxes="{XYAXES}" fovy="{FOVY}"/>
{spheres}
</worldbody>
</mujoco>"""


def main() -> None:
    xml = scene_xml()
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, HEIGHT, WIDTH)
    renderer.enable_segmentation_rendering()
    renderer.update_scene(data, "head")
    seg = renderer.render()  # (H, W, 2): object id, object type
    out = []
    for i, p in enumerate(POINTS):
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"p{i}")
        mask = (seg[:, :, 0] == gid) & (seg[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
        v, u = np.nonzero(mask)
        assert len(u) > 0, f"point {i} not visible"
        out.append({"pos": p, "centroid": [float(u.mean()), float(v.mean())], "pixels": int(len(u))})
    fixture = {
        "generator": "tools/sim/camera_fixture.py",
        "mujoco": mujoco.__version__,
        "xml": xml,
        "width": WIDTH,
        "height": HEIGHT,
        "fovy": FOVY,
        "points": out,
    }
    path = os.path.join(os.path.dirname(__file__), "..", "..", "crates", "sim", "tests", "fixtures", "camera_projection.json")
    with open(path, "w") as f:
        json.dump(fixture, f, indent=1)
    print(f"wrote {os.path.normpath(path)}")


if __name__ == "__main__":
    main()
