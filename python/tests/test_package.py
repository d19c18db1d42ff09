"""The package itself: the GIL is released during heavy calls, the stubs match the module, the
docstring examples run, and the Dask example's task gives the one-process answer."""

import doctest
import pathlib
import sys
import threading

import numpy as np
import pytest

import tomocal
from tomocal import _native

HERE = pathlib.Path(__file__).resolve().parent


def test_heavy_calls_release_the_gil(scan32):
    g, _, b = scan32
    done = threading.Event()
    errors = []

    def work():
        try:
            tomocal.reconstruct(b, g, 32, "irn", max_iter=400)  # ~0.5 s of Rust
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)
        finally:
            done.set()

    t = threading.Thread(target=work)
    ticks = 0
    t.start()
    while not done.is_set():
        ticks += 1  # Python code runs only while the worker's Rust call does not hold the GIL
    t.join()
    assert not errors
    # holding the GIL for the call would leave the loop a handful of switch intervals at most
    assert ticks > 10_000, ticks


def test_stubs_name_everything_the_module_exports():
    stub = (pathlib.Path(tomocal.__file__).parent / "_native.pyi").read_text()
    for name in dir(_native):
        if name.startswith("__") or name in ("TomocalError",):
            continue
        assert f"def {name}(" in stub or f"class {name}" in stub, name
    for name in dir(_native.Geometry):
        if not name.startswith("__"):
            assert f"def {name}(" in stub, name


def test_docstring_examples_run():
    import tomocal.core
    import tomocal.geometry

    for mod in (tomocal, tomocal.core, tomocal.geometry):
        failed, attempted = doctest.testmod(mod, raise_on_error=False)
        assert failed == 0 and attempted > 0, mod.__name__


def test_the_python_blocks_of_the_docs_run():
    blocks = []
    for doc in ("docs/python.md", "README.md"):
        text = (HERE.parents[1] / doc).read_text()
        blocks += [b.split("```", 1)[0] for b in text.split("```python\n")[1:]]
    assert len(blocks) >= 3
    for code in blocks:  # each block stands alone and asserts what it shows
        exec(compile(code, "docs", "exec"), {})


def test_dask_example_task_matches_one_process():
    sys.path.insert(0, str(HERE.parent / "examples"))
    try:
        import dask_stack
    finally:
        sys.path.pop(0)
    b, truth = dask_stack.make_slice(3, 32, 4)
    stated = dask_stack.stated_geometry(32)
    assert abs(truth.mean(axis=0)).max() < 1e-12  # zero-mean offsets: the anchored gauge
    one = dask_stack.calibrate_slice(b, stated, 32, 4, threads=1)
    two = dask_stack.calibrate_slice(b, stated, 32, 4, threads=2)
    np.testing.assert_allclose(one["image"], two["image"], atol=1e-12)
    pytest.importorskip("distributed")
    out, _ = dask_stack.run_dask([b, b], stated, 32, 4, workers=2, scheduler=None, timeout=120)
    for o in out:  # a worker process gives the same answer as this process
        np.testing.assert_allclose(o["image"], one["image"], atol=1e-12)
        np.testing.assert_allclose(o["offsets"], one["offsets"], atol=1e-12)
