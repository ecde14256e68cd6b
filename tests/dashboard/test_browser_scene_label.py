"""Issue 22, item 10: at 1280×720 the 3D view is about 330 px wide, and the command's
"r = …°" label sat at the dial's right end, under the control panel. The label now sits
above the dial's top: this test projects it with the browser's own camera (viser reports
the camera pose, field of view and canvas size of each client) and checks that the whole
label is inside the 3D view at 1280×720 and 1920×1080, and at any command r (it does not
turn with the command line).
"""

from __future__ import annotations

import math

import helpers
import numpy as np
import pytest
from helpers import wait_for

from clmpc_app.dashboard.scene import label_position

pytestmark = [pytest.mark.browser, pytest.mark.slow]

#: Half the width of "r = -45°" as drawn, px (its anchor is its bottom centre).
HALF_LABEL_PX = 36.0


def project(camera: object, point: np.ndarray) -> tuple[float, float]:
    """Pixel (u, v) of world ``point`` in ``camera`` (viser: OpenCV axes, vertical fov)."""
    w, x, y, z = camera.wxyz
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    pc = rot.T @ (np.asarray(point) - np.asarray(camera.position))
    assert pc[2] > 0, "the label is behind the camera"
    f = 0.5 * camera.image_height / math.tan(0.5 * camera.fov)
    return (f * pc[0] / pc[2] + 0.5 * camera.image_width,
            f * pc[1] / pc[2] + 0.5 * camera.image_height)


@pytest.mark.parametrize("viewport", [{"width": 1280, "height": 720},
                                      {"width": 1920, "height": 1080}])
def test_the_command_label_is_inside_the_3d_view(viewport: dict[str, int]) -> None:
    with helpers.served_dashboard("paper", {}, playing=False) as (_runner, dash), \
            helpers.dashboard_page(dash.url, viewport) as page:
        assert wait_for(lambda: any(c.camera.image_width > 0
                                    for c in dash.server.get_clients().values()), 20.0)
        client = next(c for c in dash.server.get_clients().values()
                      if c.camera.image_width > 0)
        canvas = page.evaluate("() => { const r = [...document.querySelectorAll('canvas')]"
                               ".sort((a, b) => b.width * b.height - a.width * a.height)[0]"
                               ".getBoundingClientRect(); return [r.width, r.height]; }")
        camera = client.camera
        assert camera.image_width == pytest.approx(canvas[0], abs=2)
        u, v = project(camera, label_position(dash.scene.axis))
        assert HALF_LABEL_PX < u < camera.image_width - HALF_LABEL_PX, (u, camera.image_width)
        assert 20.0 < v < camera.image_height, (v, camera.image_height)
        old = project(camera, np.array([1.3, -1.45 - 0.1, 0.0]))   # where it was: the right end
        if viewport["width"] == 1280:
            assert old[0] + 2 * HALF_LABEL_PX > camera.image_width, "the old place was cut"
