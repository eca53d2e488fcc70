"""`deeptiling serve`: the job queue and progress alone, then the routes through FastAPI's TestClient with a
tiny random network."""

import dataclasses
import io
import logging
import sys
import tempfile
import threading
import time

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("fastapi")

from fastapi.testclient import TestClient  # noqa: E402

from conftest import TINY, stripes  # noqa: E402
from deeptiling import DeeptilingError, load  # noqa: E402
from deeptiling.cli import main  # noqa: E402
from deeptiling.config import Schedule  # noqa: E402
from deeptiling.events import StageStarted, Step, TileFinished, TileStarted  # noqa: E402
from deeptiling.server import serving  # noqa: E402
from deeptiling.server.app import create_app  # noqa: E402
from deeptiling.server.config import ServeSpec  # noqa: E402
from deeptiling.server.images import Images, safe_name  # noqa: E402
from deeptiling.server.jobs import CANCELLED, DONE, FAILED, QUEUED, RUNNING, JobQueue  # noqa: E402
from deeptiling.server.progress import Phase, Progress, advance, stage_costs  # noqa: E402
from deeptiling.server.tasks import parse_request  # noqa: E402

WAIT = 60  # seconds any job of these tests may take


def png(pixels: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


# Progress ------------------------------------------------------------------------------------------------------

def test_stages_weigh_by_their_pixels_and_the_time_left_follows():
    costs = stage_costs(Schedule(scales=(4, 2, 1), iterations=(160, 40, 10)))
    assert costs == (10.0, 10.0, 10.0)
    p = advance(Progress(), StageStarted(1, 3, 2, (64, 128), 40), costs, elapsed=1.0)
    assert (p.phase, p.stage, p.size, p.fraction) == ("synthesizing", 1, (128, 64), pytest.approx(1 / 3))
    p = advance(p, Step(1, 3, 20, 40, 0.5, 2.0), costs, elapsed=3.0)
    assert p.fraction == pytest.approx(0.5) and p.eta == pytest.approx(3.0) and p.loss == 0.5
    assert advance(p, Step(1, 3, 21, 40, float("nan"), 2.0), costs, 3.0).loss is None  # JSON has no NaN
    assert advance(p, Phase("evaluating"), costs, 4.0).phase == "evaluating"


def test_a_session_that_skips_coarse_stages_weighs_the_ones_it_runs():
    costs = stage_costs(Schedule(scales=(4, 2, 1), iterations=(160, 40, 10)))
    p = advance(Progress(), StageStarted(0, 2, 2, (32, 32), 40), costs, elapsed=0.0)  # scale 4 was skipped
    assert p.fraction == 0 and p.eta is None
    assert advance(p, StageStarted(1, 2, 1, (64, 64), 10), costs, 1.0).fraction == pytest.approx(0.5)


def test_tiles_count_whole_and_the_current_one_by_its_stages():
    costs = (1.0,)
    p = advance(Progress(), TileStarted(2, 4, (0, 0, 8, 8)), costs, elapsed=10.0)
    assert (p.tile, p.tiles, p.fraction, p.eta) == (2, 4, 0.5, pytest.approx(10.0))
    p = advance(advance(p, StageStarted(0, 1, 1, (8, 8), 10), costs, 11.0), Step(0, 1, 5, 10, 1.0, 1.0), costs, 11.0)
    assert p.fraction == pytest.approx(2.5 / 4)
    assert advance(p, TileFinished(2, 4, 2.0), costs, 12.0).fraction == pytest.approx(3 / 4)


# The queue, with work functions of its own ----------------------------------------------------------------------

class Gate:
    """A work function that reports a step, then waits to be let through (reporting as it waits)."""

    def __init__(self):
        self.open = threading.Event()
        self.started: list[str] = []

    def __call__(self, request, report):
        self.started.append(request)
        report(Step(0, 1, 1, 2, 0.1, 0.0))
        while not self.open.wait(0.01):
            report(Phase("waiting at the gate"))
        return f"made {request}"


@pytest.fixture
def queue():
    gate = Gate()
    q = JobQueue(gate, (1.0,))
    q.start()
    yield q, gate
    gate.open.set()
    q.close()


def wait_for(predicate, timeout: float = WAIT):
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


def test_jobs_run_one_at_a_time_in_order_and_the_next_waits(queue):
    q, gate = queue
    first, second = q.submit("extend", "a"), q.submit("grow", "b")
    wait_for(lambda: q.get(first.id).status == RUNNING)
    assert q.get(second.id).status == QUEUED and q.waiting() == (second.id,)
    assert q.get(first.id).progress.iteration == 1
    gate.open.set()
    assert q.wait(second.id, WAIT).status == DONE
    assert q.get(first.id).result == "made a" and q.get(second.id).result == "made b"
    assert gate.started == ["a", "b"] and [j.id for j in q.jobs()] == [first.id, second.id]


def test_a_waiting_job_is_dropped_and_a_running_one_stops_at_its_next_event(queue):
    q, gate = queue
    running, waiting = q.submit("extend", "a"), q.submit("extend", "b")
    wait_for(lambda: q.get(running.id).status == RUNNING)
    assert q.cancel(waiting.id).status == CANCELLED
    assert q.cancel(running.id).cancelling
    assert q.wait(running.id, WAIT).status == CANCELLED
    assert gate.started == ["a"]  # the dropped job never ran
    assert q.get(waiting.id).started is None


@pytest.mark.parametrize("error, message", [
    (DeeptilingError("image: too small;\nuse a larger one"), "image: too small; use a larger one"),
    (KeyError("x"), "internal error (KeyError: 'x'); this is a bug, the full trace is in the server's log"),
])
def test_a_failed_job_says_why_in_one_line(error, message, caplog):
    def fail(request, report):
        raise error

    q = JobQueue(fail)
    q.start()
    with caplog.at_level(logging.ERROR, "deeptiling.server.jobs"):
        job = q.wait(q.submit("extend", "a").id, WAIT)
    q.close()
    assert (job.status, job.error) == (FAILED, message)
    assert ("Traceback" in caplog.text) == (not isinstance(error, DeeptilingError))  # a bug's trace: the log


def test_closing_drops_the_line_and_stops_the_running_job(queue):
    q, gate = queue
    running, waiting = q.submit("extend", "a"), q.submit("extend", "b")
    wait_for(lambda: q.get(running.id).status == RUNNING)
    q.close()
    assert q.get(running.id).status == CANCELLED and q.get(waiting.id).status == CANCELLED
    with pytest.raises(DeeptilingError, match="shutting down"):
        q.submit("extend", "c")


# Requests and names -------------------------------------------------------------------------------------------

@pytest.fixture
def images(tmp_path):
    store = Images(tmp_path / "work", max_pixels=10_000)
    return store, store.add(stripes(48, 48), "wall")


@pytest.mark.parametrize("body, message", [
    ([], "request: got [], expected a JSON object with a kind and an image"),
    ({"kind": "melt"}, "kind: got 'melt', expected one of extend, grow, fill, tileable"),
    ({"kind": "extend", "path": "/etc/passwd"}, "request: got 'path', expected only the fields kind, image, "
                                                "direction, factor for extend"),
    ({"kind": "extend", "image": "../../etc/passwd"}, "image: got '../../etc/passwd', expected the id of an "
                                                      "image on this server"),
    ({"kind": "extend", "image": 7}, "image: got 7, expected the id of an image on this server"),
    ({"kind": "extend", "direction": "sideways"}, "direction: got 'sideways', expected one of right, left, up, down"),
    ({"kind": "grow", "size": [1000, 1000]}, "size: got '1000x1000', expected at most 10000 pixels (the server's "
                                             "--max-pixels)"),
    ({"kind": "grow", "size": "big"}, "size: got 'big', expected WIDTHxHEIGHT, positive integers"),
    ({"kind": "grow", "size": {"w": 1}}, "size: got {'w': 1}, expected a number, a string, true or false, or a "
                                         "list of numbers"),
    ({"kind": "fill", "mask": "nope"}, "mask: got 'nope', expected the id of an image on this server"),
])
def test_a_request_is_checked_before_it_waits_in_line(images, body, message):
    store, wall = images
    if isinstance(body, dict) and "image" not in body and body.get("kind") in ("extend", "grow", "fill"):
        body = {**body, "image": wall.id}
    with pytest.raises(DeeptilingError) as error:
        parse_request(body, store)
    assert str(error.value) == message


def test_a_request_becomes_the_librarys_spec(images):
    store, wall = images
    request = parse_request({"kind": "grow", "image": wall.id, "size": [96, 64], "anchor": "center"}, store)
    assert (request.kind, request.image, request.spec.size, request.spec.anchor) == ("grow", wall.id, (96, 64),
                                                                                     "center")


@pytest.mark.parametrize("name, safe", [("wall.png", "wall"), ("../../etc/passwd", "passwd"),
                                        ("C:\\x\\my wall.tif", "my_wall"), ("", "image"), ("...", "image")])
def test_client_names_are_only_ever_display_names(name, safe):
    assert safe_name(name) == safe


@pytest.mark.parametrize("host, warned", [("127.0.0.1", False), ("127.0.0.2", False), ("::1", False),
                                          ("localhost", False), ("0.0.0.0", True), ("example.org", True)])
def test_a_host_beyond_this_machine_is_warned_about(host, warned):
    assert (serving.exposure(host) is not None) == warned


# The routes ---------------------------------------------------------------------------------------------------

@pytest.fixture
def serve(tmp_path, tiny_weights):
    """A client of a fresh server under tmp_path/work; `serve(**options)` overrides TINY and the limits."""
    clients = []

    def make(max_pixels: int = 100_000, **options):
        app = create_app(dataclasses.replace(TINY, weights=tiny_weights, **options), tmp_path / "work", max_pixels)
        client = TestClient(app)
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


def uploaded(client, pixels: np.ndarray, name: str = "wall.png") -> dict:
    response = client.post(f"/api/images?name={name}", content=png(pixels))
    assert response.status_code == 201, response.text
    return response.json()


def finished(client, job: dict) -> dict:
    end = time.monotonic() + WAIT
    while job["status"] in (QUEUED, RUNNING):
        assert time.monotonic() < end, job
        time.sleep(0.02)
        job = client.get(f"/api/jobs/{job['id']}").json()
    return job


def run_job(client, **body) -> dict:
    response = client.post("/api/jobs", json=body)
    assert response.status_code == 202, response.text
    return finished(client, response.json())


def pixels_of(client, url: str, tmp_path, suffix: str = ".png") -> np.ndarray:
    response = client.get(url)
    assert response.status_code == 200, response.text
    path = tmp_path / f"got{suffix}"
    path.write_bytes(response.content)
    return load(path).pixels


def test_the_page_and_its_files_are_served(serve):
    client = serve()
    page = client.get("/")
    assert page.status_code == 200 and "/static/app.js" in page.text
    assert client.get("/static/app.js").status_code == 200 and client.get("/static/style.css").status_code == 200
    settings = client.get("/api/settings").json()
    assert settings["max_pixels"] == 100_000 and "center" in settings["anchors"]
    assert client.get("/docs").status_code == 404  # no API pages: they would load scripts from a CDN


def test_an_upload_is_kept_bit_exact_under_an_id_made_here(serve, tmp_path):
    client = serve()
    wall = stripes(48, 48)
    info = uploaded(client, wall, "../../my wall.png")
    assert (info["name"], info["width"], info["height"], info["channels"], info["dtype"]) == (
        "my_wall", 48, 48, 3, "uint8")
    assert len(info["id"]) == 32 and client.get(f"/api/images/{info['id']}").json() == info
    assert np.array_equal(pixels_of(client, f"/api/images/{info['id']}/image.png", tmp_path), wall)
    assert not list(tmp_path.glob("**/my*wall*"))  # the name is no path


@pytest.mark.parametrize("body, status, message", [
    (b"hello", 400, "notes.txt: not an image deeptiling can read (PNG, TIFF, EXR, JPEG or another format Pillow "
                    "reads)"),
    (png(stripes(120, 100)), 400, "notes.txt: more than 10000 pixels, refused as a possible decompression bomb; "
                                  "raise the limit with --max-pixels if you trust the file"),
    (b"\0" * (10_000 * 16 + (1 << 20) + 1), 413, "notes.txt: over 1208576 bytes, more than any image of at most "
                                                 "10000 pixels takes; the server's --max-pixels raises the limit"),
])
def test_non_images_and_images_over_the_limit_are_refused(serve, tmp_path, body, status, message):
    client = serve(max_pixels=10_000)
    response = client.post("/api/images?name=notes.txt", content=body)
    assert (response.status_code, response.json()) == (status, {"error": message})
    assert not list((tmp_path / "work" / "uploads").iterdir())  # nothing of it is kept
    assert not list((tmp_path / "work" / "images").iterdir())


def test_extend_keeps_the_original_and_reports_the_evaluation(serve, tmp_path):
    client = serve()
    wall = stripes(48, 48)
    info = uploaded(client, wall)
    job = run_job(client, kind="extend", image=info["id"], direction="left")
    assert job["status"] == DONE, job["error"]
    result = job["result"]
    assert (result["image"]["name"], result["image"]["width"], result["image"]["height"]) == ("wall_left", 96, 48)
    pixels = pixels_of(client, f"/api/images/{result['image']['id']}/image.png", tmp_path)
    assert np.array_equal(pixels[:, 48:], wall)
    metrics = result["evaluation"]["metrics"]
    assert metrics["gram"] > 0 and metrics["seam"] > 0 and result["evaluation_error"] is None
    report = pixels_of(client, f"/api/images/{result['report']['id']}/image.png", tmp_path)
    assert report.shape[1] > 96 and report.shape[0] > 48
    assert job["progress"]["fraction"] == 1 and job["progress"]["phase"] == DONE and job["seconds"] > 0


def test_a_result_that_cannot_be_scored_stands_with_the_reason(serve):
    client = serve()
    info = uploaded(client, stripes(48, 48))
    job = run_job(client, kind="tileable", image=info["id"])  # bands too thin for the deepest layer
    assert job["status"] == DONE and job["result"]["image"]["name"] == "wall_tileable"
    assert job["result"]["evaluation"] is None and job["result"]["report"] is None
    assert job["result"]["evaluation_error"] == ("result: the synthesized region is too thin to score at relu4_1 "
                                                 "(8 px cells)")


def test_grow_and_fill_run_tile_by_tile_and_keep_the_known_pixels(serve, tmp_path):
    client = serve()
    wall = stripes(64, 64)
    info = uploaded(client, wall)
    job = run_job(client, kind="grow", image=info["id"], size=[96, 80], anchor="bottom-right", tile=[32, 32])
    assert job["status"] == DONE, job["error"]
    grown = pixels_of(client, f"/api/images/{job['result']['image']['id']}/image.png", tmp_path)
    assert grown.shape == (80, 96, 3) and np.array_equal(grown[16:, 32:], wall)
    assert job["progress"]["tiles"] == job["progress"]["tiles_done"] > 1

    mask = np.zeros((64, 64), np.uint8)
    mask[20:40, 24:44] = 255
    hole = uploaded(client, mask, "mask.png")
    job = run_job(client, kind="fill", image=info["id"], mask=hole["id"])
    assert job["status"] == DONE, job["error"]
    filled = pixels_of(client, f"/api/images/{job['result']['image']['id']}/image.png", tmp_path)
    assert np.array_equal(filled[mask == 0], wall[mask == 0]) and not np.array_equal(filled, wall)
    assert job["result"]["evaluation"]["seams"][0]["name"] == "boundary"
    assert not list((tmp_path / "work" / "jobs").iterdir())  # a tiled job's store goes when it is done


def test_a_job_waits_in_line_behind_another_and_either_can_be_cancelled(serve):
    client = serve(preset="paper", iterations=(100_000,))  # Adam runs until cancelled; L-BFGS may stop early
    info = uploaded(client, stripes(48, 48))
    first = client.post("/api/jobs", json={"kind": "extend", "image": info["id"]}).json()
    end = time.monotonic() + WAIT
    while client.get(f"/api/jobs/{first['id']}").json()["progress"]["iteration"] < 1:
        assert time.monotonic() < end
        time.sleep(0.02)
    second = client.post("/api/jobs", json={"kind": "tileable", "image": info["id"]}).json()
    assert second["status"] == QUEUED and second["position"] == 0
    listed = client.get("/api/jobs").json()["jobs"]
    assert [(j["id"], j["status"]) for j in listed] == [(first["id"], RUNNING), (second["id"], QUEUED)]
    dropped = client.post(f"/api/jobs/{second['id']}/cancel").json()
    assert dropped["status"] == CANCELLED and dropped["position"] is None
    assert client.post(f"/api/jobs/{first['id']}/cancel").json()["cancelling"]
    stopped = finished(client, client.get(f"/api/jobs/{first['id']}").json())
    assert (stopped["status"], stopped["result"], stopped["error"]) == (CANCELLED, None, None)
    assert client.get(f"/api/jobs/{second['id']}").json()["progress"]["phase"] == CANCELLED


def test_a_failing_job_shows_the_librarys_one_line_error(serve):
    client = serve()
    small = uploaded(client, stripes(20, 20))
    job = run_job(client, kind="extend", image=small["id"])
    assert (job["status"], job["error"]) == (FAILED, "image: 20x20 is too small; the network needs at least 32x32 "
                                                     "pixels (pool4 must keep 2x2 positions)")
    wall = uploaded(client, stripes(48, 48))
    empty = uploaded(client, np.zeros((48, 48), np.uint8), "mask.png")
    job = run_job(client, kind="fill", image=wall["id"], mask=empty["id"])
    assert (job["status"], job["error"]) == (FAILED, "mask: nothing to fill; no pixel is marked missing")
    job = run_job(client, kind="fill", image=wall["id"], mask=small["id"])
    assert job["error"] == "mask: got '20x20', expected the image's size 48x48"


def test_every_format_downloads_as_the_library_writes_it(serve, tmp_path):
    client = serve()
    wall = stripes(48, 48)
    info = uploaded(client, wall)
    for fmt, expected in [("png", wall), ("tif", wall), ("exr", wall.astype(np.float32) / 255)]:
        response = client.get(f"/api/images/{info['id']}/download/{fmt}")
        assert response.headers["content-disposition"] == f'attachment; filename="wall.{fmt}"'
        assert np.allclose(pixels_of(client, f"/api/images/{info['id']}/download/{fmt}", tmp_path, f".{fmt}"),
                           expected, atol=1e-3)
    assert client.get(f"/api/images/{info['id']}/download/jpg").json() == {
        "error": "format: got 'jpg', expected one of png, tif, exr"}
    grey16 = uploaded(client, (stripes(48, 48)[..., 0].astype(np.uint16) * 257), "height.png")
    assert grey16["dtype"] == "uint16" and grey16["losses"]["png"] is None
    assert grey16["losses"]["exr"] is None  # 16-bit integers become float: nothing lost


@pytest.mark.parametrize("url", [
    "/api/images/..%2F..%2Fpyproject.toml",
    "/api/images/..%2F..%2Fpyproject.toml/image.png",
    "/api/images/%2E%2E/image.png",
    "/api/jobs/..%2Fimages",
    "/static/..%2Fapp.py",
    "/static/../app.py",
    "/static/%2e%2e/%2e%2e/config.py",
])
def test_no_path_the_client_sends_is_opened(serve, url):
    client = serve()
    response = client.get(url)
    assert response.status_code == 404, (url, response.text)
    assert b"import" not in response.content


def test_a_download_format_is_no_path_either(serve):
    client = serve()
    info = uploaded(client, stripes(48, 48))
    for fmt in ("..%2Fpixels.npy", "%2E%2E%2F..%2F..%2Fpyproject.toml", "npy"):
        response = client.get(f"/api/images/{info['id']}/download/{fmt}")
        assert response.status_code in (400, 404) and b"NUMPY" not in response.content


def test_files_stay_in_the_working_folder(serve, tmp_path, monkeypatch):
    system_temp = tmp_path / "temp"
    system_temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(system_temp))  # where anything written "elsewhere" would go
    client = serve()
    info = uploaded(client, stripes(64, 64), "/tmp/evil.png")
    mask = uploaded(client, np.pad(np.full((8, 8), 255, np.uint8), 28), "mask.png")
    for job in [dict(kind="extend"), dict(kind="grow", size=[96, 64]), dict(kind="fill", mask=mask["id"])]:
        assert run_job(client, image=info["id"], **job)["status"] == DONE
    client.get(f"/api/images/{info['id']}/download/tif")
    assert not list(system_temp.iterdir())
    assert {p.name for p in tmp_path.iterdir()} == {"work", "temp", "tiny.pth"}


def test_another_host_name_and_another_sites_page_are_refused(tmp_path, tiny_weights):
    app = create_app(dataclasses.replace(TINY, weights=tiny_weights), tmp_path / "work", hosts=("testserver",))
    with TestClient(app) as client:
        rebound = client.get("/api/settings", headers={"host": "evil.example:8000"})  # DNS rebinding
        assert (rebound.status_code, rebound.json()) == (403, {
            "error": "host: got 'evil.example:8000', expected one of testserver (with the port)"})
        assert client.get("/", headers={"host": "[::1"}).status_code == 403  # no host at all
        info = client.post("/api/images?name=w.png", content=png(stripes(48, 48)),
                           headers={"origin": "http://testserver"}).json()  # the page's own
        forged = client.post("/api/jobs", json={"kind": "extend", "image": info["id"]},
                             headers={"origin": "https://evil.example"})
        assert (forged.status_code, forged.json()) == (403, {
            "error": "origin: got 'https://evil.example', expected this page's own; another site's page cannot "
                     "send jobs here"})
        assert client.get("/api/jobs").json() == {"jobs": []}


def test_a_loopback_server_answers_to_its_own_names_only():
    assert serving.page_hosts("127.0.0.1") == ("127.0.0.1", "localhost", "::1")
    assert serving.page_hosts("0.0.0.0") is None  # open to the network anyway: any name


# The command --------------------------------------------------------------------------------------------------

def test_serve_refuses_a_working_folder_that_is_a_file(tmp_path, tiny_weights, capsys):
    (tmp_path / "file").write_text("x")
    code = main(["serve", "--workdir", str(tmp_path / "file"), "--weights", tiny_weights, "--device", "cpu"])
    assert code == 1 and capsys.readouterr().err == (f"deeptiling serve: error: workdir: {tmp_path / 'file'} is a "
                                                     "file; expected a folder\n")


def test_serve_says_when_its_port_is_taken(tmp_path, tiny_weights, capsys):
    with serving.listen(ServeSpec(port=0)) as taken:
        port = taken.getsockname()[1]
        code = main(["serve", "--port", str(port), "--workdir", str(tmp_path / "w"), "--weights", tiny_weights,
                     "--device", "cpu"])
    err = capsys.readouterr().err
    assert code == 1 and f"port: cannot listen on 127.0.0.1:{port} (" in err and "pass another --port" in err


def test_serve_without_its_extra_says_how_to_install_it(monkeypatch, capsys):
    monkeypatch.delitem(sys.modules, "deeptiling.server.app")
    monkeypatch.setitem(sys.modules, "fastapi", None)  # as if not installed
    assert main(["serve"]) == 1
    assert capsys.readouterr().err == ("deeptiling serve: error: serve: fastapi is not installed; install the extra: "
                                       "pip install 'deeptiling[serve]'\n")


def test_serve_flags_are_checked(capsys):
    assert main(["serve", "--port", "70000"]) == 2
    assert capsys.readouterr().err == "deeptiling serve: error: port: got 70000, expected an integer from 0 to 65535\n"
