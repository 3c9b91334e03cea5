"""openemma-record: the mp4 decodes with the expected frames, the PNG figure, stored runs are used."""
import json

import cv2
import numpy as np
import pytest
from PIL import Image

from openemma.cli.eval import EvalArgs, run as run_eval
from openemma.cli.record import RecordArgs, run


def test_video_of_a_scene_decodes_with_the_expected_frames(demo_root, tmp_path):
    out = run(RecordArgs(scene="scene-0001", out=tmp_path / "demo.mp4", dataroot=demo_root, from_keyframe=10,
                         to_keyframe=14, width=960, height=540))
    cap = cv2.VideoCapture(str(out))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    assert len(frames) == 5 == int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    assert frames[0].shape == (540, 960, 3)
    for f in frames:
        assert f.std() > 20  # camera, bird's-eye and text, not a blank frame
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 2  # the scene moves


def test_figure_from_a_results_file_shows_its_prediction(demo_root, tmp_path, capsys):
    run_eval(EvalArgs(out=tmp_path / "eval", dataroot=demo_root, scenes=("scene-0002",), progress=False))
    lines = [json.loads(l) for l in (tmp_path / "eval" / "results.jsonl").read_text().splitlines()]
    target = lines[5]
    from openemma.data import open_dataset
    keyframe = open_dataset(demo_root).sample_tokens("scene-0002").index(target["sample_token"])
    with_run = run(RecordArgs(scene="scene-0002", keyframe=keyframe, out=tmp_path / "fig.png", dataroot=demo_root,
                              results=tmp_path / "eval", width=2560, height=1440))
    assert capsys.readouterr().out.splitlines()[-1] == \
        f"wrote {tmp_path / 'fig.png'} (scene-0002 keyframe {keyframe}, 2560x1440, a stored run)"
    img = np.asarray(Image.open(with_run))
    assert img.shape == (1440, 2560, 3)
    # the predicted corridor is drawn in the prediction colour (30, 140, 255) on the camera image
    blue = (np.abs(img[..., 0].astype(int) - 30) < 25) & (np.abs(img[..., 1].astype(int) - 140) < 25) & \
           (img[..., 2] > 220)
    assert blue[: int(1440 * 0.7)].sum() > 500


def test_bad_inputs_say_what_is_wrong(demo_root, tmp_path):
    from openemma.data import DatasetError
    with pytest.raises(DatasetError, match="no scene 'scene-9999'"):
        run(RecordArgs(scene="scene-9999", out=tmp_path / "x.mp4", dataroot=demo_root))
    with pytest.raises(ValueError, match="outside scene-0001"):
        run(RecordArgs(scene="scene-0001", keyframe=99, out=tmp_path / "x.png", dataroot=demo_root))
    with pytest.raises(FileNotFoundError, match="no results file"):
        run(RecordArgs(scene="scene-0001", out=tmp_path / "x.mp4", dataroot=demo_root, results=tmp_path / "none"))


@pytest.mark.browser
def test_viser_recording_plays_in_the_viser_client(demo_root, tmp_path):
    """The .viser file over HTTP (the viser client with ?playbackPath=) and the one-file HTML from file://."""
    import functools
    import http.server
    import io
    import shutil
    import threading

    from playwright.sync_api import sync_playwright

    from inspector.scene_recorder import _CLIENT_HTML, export_html, record_viser
    from openemma.data import open_dataset

    from .browser import launch_chromium, wait_until

    ds = open_dataset(demo_root)
    rec = record_viser(ds, "scene-0004", {}, tmp_path / "site" / "night.viser")
    assert rec.stat().st_size > 100_000
    shutil.copy(_CLIENT_HTML, tmp_path / "site" / "index.html")
    html = export_html(rec, tmp_path / "night.html")
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path / "site"))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        with sync_playwright() as p:
            browser = launch_chromium(p)
            for url in (f"http://127.0.0.1:{httpd.server_address[1]}/index.html?playbackPath=/night.viser",
                        html.as_uri()):
                page = browser.new_page(viewport={"width": 800, "height": 500})
                page.goto(url)

                def drawn():  # LiDAR, boxes and the car; an empty viser page is flat white
                    shot = np.asarray(Image.open(io.BytesIO(page.screenshot())))[:, :, :3]
                    return shot[160:440, 320:].std() > 15  # clear of the software-WebGL notice and the player bar
                wait_until(drawn, timeout_s=90, interval_s=2.0, what=f"the recording drawn at {url}")
                page.close()
            browser.close()
    finally:
        httpd.shutdown()


def test_the_camera_path_video_films_from_behind_the_car_in_either_reference_frame():
    from inspector.scene_recorder import CHASE, chase_camera
    from openemma.geometry import T_from_pose, invert, rotation_matrices, wxyz_of
    eye, wxyz = chase_camera(np.eye(4))  # the ego frame: the chase camera as given
    np.testing.assert_allclose(eye, CHASE["position"])
    T_world_car = T_from_pose([310.0, -42.0, 1.5], wxyz_of(np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])))
    eye_world, wxyz_world = chase_camera(T_world_car)  # the world frame: the car heads +y, far from the origin
    np.testing.assert_allclose(invert(T_world_car) @ [*eye_world, 1.0], [*CHASE["position"], 1.0], atol=1e-9)
    R_ego, R_world = rotation_matrices([wxyz, wxyz_world])
    np.testing.assert_allclose(R_world, T_world_car[:3, :3] @ R_ego, atol=1e-9)  # turned with the car
    look = np.array(CHASE["look_at"]) - np.array(CHASE["position"])
    np.testing.assert_allclose(R_ego[:, 2], look / np.linalg.norm(look), atol=1e-9)  # +z looks at the target
    assert R_ego[2, 1] < 0  # +y (image down) points down in the scene: the camera is upright
