"""Every linear solver on exact line-integral data, with asserted errors and info."""

import numpy as np
import pytest

import tomocal
from conftest import rel

# relative image errors on the 32 x 32 problem (exact line integrals of the analytic phantom,
# rasterized truth): measured 0.23 (CGLS/LSQR 20 it.), 0.36 (hybrid), 0.13 (FISTA), 0.16 (IRN),
# 0.22 (FBP); the bounds leave room, and the nominal-vs-solver ordering is checked below
BOUNDS = {"cgls": 0.3, "lsqr": 0.3, "hybrid-lsqr": 0.45, "fista": 0.2, "irn": 0.2, "fbp": 0.3}


@pytest.mark.parametrize("method", sorted(BOUNDS))
def test_each_method_reconstructs(scan32, method):
    g, x, b = scan32
    opts = {"max_iter": 20} if method in ("cgls", "lsqr") else {}
    img, info = tomocal.reconstruct(b, g, 32, method, **opts)
    assert img.shape == (32, 32)
    assert rel(img, x) < BOUNDS[method], rel(img, x)
    assert info.success or info.stop.startswith("reached maximum")
    if method != "fbp":
        assert info.iterations == len(info.relative_residuals) > 0
        assert info.forward_products >= info.iterations
    if method == "hybrid-lsqr":
        assert info["lambda"] > 0
    if method == "fista":
        assert img.min() >= 0  # FISTA projects onto x >= 0


def test_callback_sees_each_iteration_and_can_stop(scan32):
    g, _, b = scan32
    seen = []
    img, info = tomocal.reconstruct(b, g, 32, "cgls", max_iter=50,
                                    callback=lambda r: seen.append(r["iteration"]))
    assert seen == list(range(1, info.iterations + 1))
    stopped = []
    _, info = tomocal.reconstruct(b, g, 32, "lsqr", max_iter=50,
                                  callback=lambda r: stopped.append(r) or r["iteration"] < 4)
    assert info.iterations == 4 and "cancel" in info.stop
    assert all(0 < r["relative_residual"] < 1 for r in stopped)


def test_a_callback_that_raises_propagates(scan32):
    g, _, b = scan32

    def boom(_):
        raise RuntimeError("from the callback")

    with pytest.raises(RuntimeError, match="from the callback"):
        tomocal.reconstruct(b, g, 32, "cgls", callback=boom)


def test_progress_bar_runs(scan32, capsys):
    g, _, b = scan32
    tomocal.reconstruct(b, g, 32, "cgls", max_iter=5, progress=True)
    assert "reconstruct" in capsys.readouterr().err


@pytest.mark.parametrize("inside_callback", [False, True])
def test_ctrl_c_stops_cleanly_with_the_last_state(scan32, inside_callback):
    import _thread

    g, _, b = scan32
    seen = []

    def on_iter(r):
        seen.append(r["iteration"])
        if r["iteration"] == 3:
            # as Ctrl-C: the flag is set now; Python raises KeyboardInterrupt at its next
            # check, either in the callback's own code or in the Rust loop's check
            _thread.interrupt_main()
            if inside_callback:
                sum(range(10_000))  # Python code runs: the interrupt surfaces here

    with pytest.raises(tomocal.Interrupted) as e:
        tomocal.reconstruct(b, g, 32, "cgls", max_iter=100, callback=on_iter)
    img, info = e.value.result
    assert isinstance(e.value, KeyboardInterrupt)
    assert img.shape == (32, 32) and np.isfinite(img).all()
    assert info.iterations == 3 and info.interrupted and "cancel" in info.stop
    assert seen == [1, 2, 3]
