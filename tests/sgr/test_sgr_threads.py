"""Thread pools of worker processes: every pool gets the worker's share of the cores."""

import json
import subprocess
import sys

import pytest

from sgr.utils import threads


def test_threads_per_worker_splits_the_cores(monkeypatch):
    monkeypatch.setattr(threads, "cpu_count", lambda: 8)
    assert [threads.threads_per_worker(w) for w in (1, 2, 3, 8, 16)] == [8, 4, 2, 1, 1]
    with pytest.raises(ValueError, match="workers must be >= 1"):
        threads.threads_per_worker(0)
    with pytest.raises(ValueError, match="threads must be >= 1"):
        threads.limit_threads(0)


def _pools_after(code: str) -> dict:
    script = (
        "import json, numpy, torch\n"  # numpy's OpenBLAS is loaded before the limit, as in a worker
        "from threadpoolctl import threadpool_info\n"
        "from sgr.utils import threads\n"
        f"{code}\n"
        "import os\n"
        "print(json.dumps(dict(blas=[p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas'],"
        " torch=torch.get_num_threads(), env={v: os.environ.get(v) for v in threads.THREAD_ENV})))\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.e2e
def test_limit_threads_reaches_blas_torch_and_the_renderer():
    got = _pools_after("threads.limit_threads(1)")
    assert got["blas"] and set(got["blas"]) == {1}
    assert got["torch"] == 1
    assert got["env"] == {v: "1" for v in threads.THREAD_ENV}  # LP_NUM_THREADS is read when lavapipe starts


@pytest.mark.e2e
def test_limit_blas_is_scoped():
    got = _pools_after("ctx = threads.limit_blas(1)\nctx.__enter__()")
    assert set(got["blas"]) == {1}
    restored = _pools_after("with threads.limit_blas(1):\n    pass")
    assert restored["blas"] == _pools_after("pass")["blas"]  # the limit ends with the block
