"""Grow and fill on Dask: the same image whatever runs the tiles, dependencies respected, faults survived."""

import contextlib
import dataclasses
import os
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import GUIDED, QUICK_CLI, TINY, stripes
from deeptiling import Cancelled, GrowSpec, Session, TileFinished
from deeptiling.plan import dependencies, grid, grow_order
from deeptiling.runner import TileJob, run_tiles
from deeptiling.store import Canvas, Job, open_job

distributed = pytest.importorskip("distributed")

# A row of tiles grown both ways from a centred exemplar: tiles on opposite sides, and those more than a
# margin apart, do not depend on each other, so two workers run them at once.
SPEC = GrowSpec((608, 32), anchor="center", tile=(32, 32))


@contextlib.contextmanager
def local_client(workers: int):
    """A client of a local cluster of `workers` one-thread worker processes."""
    with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def client():
    with local_client(2) as c:
        yield c


@pytest.fixture
def one_thread():
    """Torch on one thread here, as on every Dask worker: float sums in another order round differently."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def grown(encoder, tmp_path: Path, name: str, **kwargs) -> np.ndarray:
    session = Session(stripes(32, 32), TINY, encoder=encoder)
    return np.asarray(session.grow(SPEC, tmp_path / name, **kwargs).pixels)


def test_in_process_one_worker_and_two_workers_give_the_same_image(encoder, client, tmp_path, one_thread):
    alone = grown(encoder, tmp_path, "alone")
    with local_client(1) as one:
        assert np.array_equal(grown(encoder, tmp_path, "one", client=one), alone)
    assert np.array_equal(grown(encoder, tmp_path, "two", client=client), alone)
    assert not np.array_equal(alone[:, :32], alone[:, 288:320])  # tiles differ: each from its own noise


def test_a_guided_grow_gives_the_same_image_on_two_workers(encoder, client, tmp_path, one_thread):
    # The guide is made in the client, into the store, before any tile; the workers' tiles refine it.
    spec = GrowSpec((640, 64), anchor="center", tile=(64, 64), guide=True)
    session = Session(stripes(64, 64), GUIDED, encoder=encoder)
    alone = np.asarray(session.grow(spec, tmp_path / "alone").pixels)
    assert np.array_equal(np.asarray(session.grow(spec, tmp_path / "two", client=client).pixels), alone)
    unguided = session.grow(dataclasses.replace(spec, guide=False), tmp_path / "unguided")
    assert not np.array_equal(np.asarray(unguided.pixels), alone)


class Constant:
    """A stand-in `WindowSynthesis`: waits, then writes a value derived from the tile's seed. With `kills`,
    each call takes one of those files not made yet, made atomically, and kills its worker; the first calls
    take one of the `spares` instead, if any is left, and go on."""

    def __init__(self, wait: float = 0.0, kills: tuple[Path, ...] = (), spares: tuple[Path, ...] = ()):
        self.wait, self.kills, self.spares = wait, kills, spares

    def __call__(self, pixels, known, synth, seed, callback) -> float:
        time.sleep(self.wait)
        if not any(map(taken, self.spares)) and any(map(taken, self.kills)):
            os._exit(1)
        pixels[synth] = seed % 251
        return 0.0


def taken(token: Path) -> bool:
    """Whether this call made the file `token` (atomically: of calls in several processes, only one does)."""
    try:
        os.close(os.open(token, os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return False
    return True


def row_job(location: Path, synthesize) -> tuple[TileJob, list, Job]:
    """A job of a 608x32 row of 32x32 tiles, the middle one known, the others made outward on both sides."""
    size, tile, known = (608, 32), (32, 32), (288, 0, 32, 32)
    tiles = grow_order([t for t in grid(size, tile, known[:2]) if t != known], known)

    def prepare(group):
        canvas = Canvas.create(group, (32, 608, 3), np.uint8, tile, known[:2])
        canvas.write(known, np.full((32, 32, 3), 7, np.uint8), np.ones((32, 32), bool))

    job = open_job(location, {"test": 1}, False, len(tiles), prepare)
    return TileJob(location, tuple(tiles), 0, synthesize), dependencies(tiles, size), job


def test_a_tile_never_starts_before_those_it_depends_on(client, tmp_path):
    task, after, job = row_job(tmp_path / "job", Constant(wait=0.3))
    results = {r.index: r for r in run_tiles(task, after, job.done(), client=client)}
    assert sorted(results) == list(range(len(task.tiles))) and job.done().all()
    for i, before in enumerate(after):
        assert before == tuple(j for j in range(i) if abs(task.tiles[j][0] - task.tiles[i][0]) < 32 + 128)
        assert all(results[i].started >= results[j].finished for j in before)
    spans = sorted((r.started, r.finished) for r in results.values())
    overlapping = sum(b[0] < a[1] for a, b in zip(spans, spans[1:]))
    assert overlapping >= 4, spans  # the two sides, once apart, ran at once


@pytest.mark.parametrize("workers", [1, 2])
def test_workers_killed_mid_tile_lose_only_their_tiles(client, tmp_path, workers):
    """One worker lost: Dask runs its tile elsewhere. Both lost at once (the first two tiles, on opposite
    sides, run together): the job they held is gone with them, and is sent again."""
    task, after, job = row_job(tmp_path / "clean", Constant())
    run_tiles(task, after, job.done())
    clean = np.asarray(job.canvas)
    kills = tuple(tmp_path / f"killed{i}" for i in range(workers))
    task, after, job = row_job(tmp_path / "job", Constant(wait=0.5 * (workers - 1), kills=kills))
    run_tiles(task, after, job.done(), client=client)
    assert all(k.exists() for k in kills) and job.done().all()
    assert np.array_equal(np.asarray(job.canvas), clean)


def test_tiles_stored_before_every_worker_was_lost_are_each_reported_finished_once(tmp_path):
    """Both workers are lost at the fifth and sixth tiles, while the client still holds back (in its callback)
    the results of tiles they had finished and stored: those results are gone with the workers, and the tiles
    are reported from the store when the job is sent again. On a cluster of its own: in one run a killed
    worker was not back a minute later, which the module's cluster would have carried into the next test."""
    task, after, job = row_job(tmp_path / "clean", Constant())
    run_tiles(task, after, job.done())
    clean = np.asarray(job.canvas)
    kills = tuple(tmp_path / f"killed{i}" for i in range(2))
    spares = tuple(tmp_path / f"spare{i}" for i in range(4))
    task, after, job = row_job(tmp_path / "job", Constant(wait=0.2, kills=kills, spares=spares))
    finished = []

    def slow_to_listen(event):
        if isinstance(event, TileFinished):
            if not finished:
                time.sleep(3)  # the workers go on, store two tiles each and die at their next
            finished.append(event)
    with local_client(2) as client:
        run_tiles(task, after, job.done(), slow_to_listen, client=client)
    assert all(k.exists() for k in kills) and job.done().all()
    assert sorted(e.index for e in finished) == list(range(len(task.tiles)))
    assert any(np.isnan(e.seconds) for e in finished)  # a stored tile whose result was lost
    assert np.array_equal(np.asarray(job.canvas), clean)


def test_a_cancelled_cluster_job_resumes_to_the_same_image(encoder, client, tmp_path):
    alone = grown(encoder, tmp_path, "alone", client=client)
    finished = []

    def cancel_after_two(event):
        if isinstance(event, TileFinished):
            finished.append(event.index)
            if len(finished) == 2:
                raise Cancelled
    with pytest.raises(Cancelled):
        grown(encoder, tmp_path, "job", client=client, callback=cancel_after_two)
    done = Job.open(tmp_path / "job").done()
    assert 2 <= done.sum() < len(done)
    assert np.array_equal(grown(encoder, tmp_path, "job", client=client, resume=True), alone)


def test_a_tile_half_written_when_killed_is_redone(tmp_path, monkeypatch):
    task, after, job = row_job(tmp_path / "clean", Constant())
    run_tiles(task, after, job.done())
    clean = np.asarray(job.canvas)

    task, after, job = row_job(tmp_path / "job", Constant())
    write = Canvas.write

    def die_after_the_pixels_of_tile_3(self, box, pixels, known):
        if box == task.tiles[3]:
            self._pixels[self._index(box)] = pixels + 1  # a torn tile, never marked done
            raise KeyboardInterrupt
        write(self, box, pixels, known)
    monkeypatch.setattr(Canvas, "write", die_after_the_pixels_of_tile_3)
    with pytest.raises(KeyboardInterrupt):
        run_tiles(task, after, job.done())
    assert job.done().tolist()[:4] == [True, True, True, False]
    monkeypatch.setattr(Canvas, "write", write)
    run_tiles(task, after, job.done())
    assert np.array_equal(np.asarray(job.canvas), clean)


def test_the_cli_runs_on_local_workers_and_keeps_the_store_if_asked(tmp_path, tiny_weights, capsys, monkeypatch):
    from PIL import Image

    from deeptiling import load
    from deeptiling.cli import main

    Image.fromarray(stripes(32, 32)).save(tmp_path / "w.png")
    args = ["grow", str(tmp_path / "w.png"), "--size", "96x32", "--tile", "32x32", "--weights", tiny_weights,
            *QUICK_CLI]
    assert main(args + ["-o", str(tmp_path / "a.png"), "--workers", "1"]) == 0
    assert main(args + ["-o", str(tmp_path / "b.png"), "--workers", "2", "--keep-store"]) == 0
    assert np.array_equal(load(tmp_path / "a.png").pixels, load(tmp_path / "b.png").pixels)
    assert Job.open(tmp_path / "b.png.deeptiling").done().all()
    monkeypatch.setattr("deeptiling.cli.CONNECT_TIMEOUT", "1s")
    assert main(args + ["-o", str(tmp_path / "c.png"), "--scheduler", "tcp://127.0.0.1:1"]) == 1
    assert "scheduler: cannot reach the Dask scheduler at tcp://127.0.0.1:1" in capsys.readouterr().err


def test_a_store_at_an_fsspec_url_holds_the_job_and_is_removed(encoder, tmp_path):
    from deeptiling.store import remove

    session = Session(stripes(32, 32), TINY, encoder=encoder)
    first = session.grow(GrowSpec((96, 32), tile=(32, 32)), "memory://deeptiling-test/job.zarr", max_tiles=1)
    assert not first.complete and Job.open("memory://deeptiling-test/job.zarr").done().tolist() == [True, False]
    rest = session.grow(GrowSpec((96, 32), tile=(32, 32)), "memory://deeptiling-test/job.zarr", resume=True)
    assert rest.complete and np.asarray(rest.pixels).shape == (32, 96, 3)
    assert np.array_equal(np.asarray(rest.pixels), grown_small(encoder, tmp_path))
    remove("memory://deeptiling-test/job.zarr")
    with pytest.raises(Exception):
        Job.open("memory://deeptiling-test/job.zarr")


def grown_small(encoder, tmp_path: Path) -> np.ndarray:
    grown = Session(stripes(32, 32), TINY, encoder=encoder).grow(GrowSpec((96, 32), tile=(32, 32)), tmp_path / "s")
    return np.asarray(grown.pixels)
