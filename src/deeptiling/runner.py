"""The job loop of grow and fill: every tile not done yet, as a Dask task after the tiles it depends on, run in
this process (Dask's synchronous scheduler) or on a Dask distributed cluster. One graph, either scheduler.

The session hands the loop a plain function that synthesizes one window (`WindowSynthesis`); a task reads its
window from the store, calls it, writes its tile's chunks and marks the tile done. On a cluster the function
and the store's location travel to the workers, so both must pickle, and the store must be reachable from
every worker.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .events import Callback, TiledJobStarted, TileFinished, TileStarted, ignore
from .layouts import Box
from .plan import tile_seed, window_of
from .store import Job, Location

# (pixels, known, synth, seed, callback): synthesize the `synth` pixels of a window of stacked
# canvas `pixels` in place, beside the `known` ones, from noise seeded by `seed`, reporting through `callback`.
WindowSynthesis = Callable[[np.ndarray, np.ndarray, np.ndarray, int, Callback], None]
# How many times Dask reruns a tile whose task failed; a lost worker is rescheduled apart from these.
RETRIES = 2
# How many times the job is sent to the cluster again after every worker that held it was lost at once.
RESENDS = 2


@dataclass(frozen=True)
class TileJob:
    """What any tile of a job needs, sent once to each worker that runs one."""

    location: Location  # the job's store
    tiles: tuple[Box, ...]  # in processing order
    seed: int  # tile `index` starts from the noise of `tile_seed(seed, index)`
    synthesize: WindowSynthesis


@dataclass(frozen=True)
class TileResult:
    index: int
    started: float  # wall-clock times (time.time()) on the machine that ran it
    finished: float


def make_tile(job: TileJob, index: int, callback: Callback = ignore, *after: TileResult) -> TileResult:
    """Synthesize tile `index` in its window and store it, then mark it done. `after`: the results of the
    tiles it depends on, only there so that Dask runs it after them."""
    started = time.time()
    callback(TileStarted(index, len(job.tiles), job.tiles[index]))
    store = Job.open(job.location)
    canvas = store.canvas
    tile = job.tiles[index]
    window = window_of(tile, canvas.shape[1::-1])
    pixels, known = canvas.read(window)
    (x0, y0), (x, y, w, h) = window[:2], tile
    inside = (slice(y - y0, y - y0 + h), slice(x - x0, x - x0 + w))
    synth = np.zeros_like(known)
    synth[inside] = True
    synth &= ~known
    if synth.any():
        job.synthesize(pixels, known, synth, tile_seed(job.seed, index), callback)
        canvas.write(tile, pixels[inside], (known | synth)[inside])
    store.mark_done(index)
    result = TileResult(index, started, time.time())
    callback(TileFinished(index, len(job.tiles), result.finished - started))
    return result


def run_tiles(job: TileJob, after: list[tuple[int, ...]], done: np.ndarray, callback: Callback = ignore,
              client=None, max_tiles: int | None = None) -> list[TileResult]:
    """Run the tiles not `done`, each after the tiles of `after` it depends on; at most `max_tiles` of them
    (the first not done, in order, so those they depend on are among them). With a Dask distributed `client`
    they run on its cluster and `callback` hears of each as it finishes; without, in this process, with every
    event. Returns the results in the order they finished."""
    import dask

    todo = [i for i in range(len(job.tiles)) if not done[i]][:max_tiles]
    callback(TiledJobStarted(len(job.tiles), int(np.count_nonzero(done))))
    if client is None:
        shared = dask.delayed(job, name=f"deeptiling-job-{uuid.uuid4().hex[:8]}", traverse=False)
        results = list(dask.compute(*_graph(shared, todo, after, callback), scheduler="sync"))
        return sorted(results, key=lambda r: r.finished)
    return _on_cluster(client, job, todo, after, callback)


def _graph(shared, todo: list[int], after: list[tuple[int, ...]], callback: Callback) -> list:
    """One delayed task per tile of `todo`, depending on those of its earlier tiles still to do; `shared` is
    the TileJob as a delayed value, or a future of it on a cluster."""
    import dask

    run = uuid.uuid4().hex[:8]
    made: dict[int, object] = {}
    for i in todo:
        before = [made[j] for j in after[i] if j in made]
        made[i] = dask.delayed(make_tile)(shared, i, callback, *before, dask_key_name=f"deeptiling-tile-{i}-{run}")
    return list(made.values())


def _on_cluster(client, job: TileJob, todo: list[int], after: list[tuple[int, ...]],
                callback: Callback) -> list[TileResult]:
    """Run the tiles of `todo` on a distributed client, reporting each finished tile; on any error, a cancel
    from the callback or Ctrl-C, the tiles still pending are cancelled (those finished stay done in the store).
    If every worker that held the job is lost at once (Dask then cancels the tiles that needed it), the job is
    sent again and the tiles not done in the store go on, up to `RESENDS` times; a tile the store holds whose
    result was lost with its worker is reported then, its time unknown (nan)."""
    from distributed import as_completed
    from distributed.client import FutureCancelledError

    results: list[TileResult] = []
    resends = 0
    while True:
        # on every worker beforehand: each holds it once, and where it lies does not pull every tile there
        shared = client.scatter(job, broadcast=True, hash=False)
        futures = client.compute(_graph(shared, todo, after, ignore), retries=RETRIES)
        try:
            for future in as_completed(futures):
                result = future.result()
                results.append(result)
                callback(TileFinished(result.index, len(job.tiles), result.finished - result.started))
            return results
        except FutureCancelledError:
            if resends == RESENDS:
                raise
            resends += 1
            done = Job.open(job.location).done()  # what the lost attempt finished
            reported = {r.index for r in results}
            for i in todo:
                if done[i] and i not in reported:  # stored, but its result was lost with its worker
                    callback(TileFinished(i, len(job.tiles), math.nan))
            todo = [i for i in todo if not done[i]]
        finally:
            client.cancel(futures)
