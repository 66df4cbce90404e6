"""The C drift of the gas (`refsolver.integrator.predict_gas`) gives bitwise
the numpy expressions it replaced (issue 19: the step loop's per-particle
work in C)."""
import numpy as np

from refsolver.integrator import predict_gas


def test_predict_gas_is_bitwise_the_numpy_drift():
    rng = np.random.default_rng(19)
    n = 5000
    mem = {"g_pos0": rng.normal(size=(n, 3)) * 50, "g_vel0": rng.normal(size=(n, 3)) * 10,
           "g_acc0": rng.normal(size=(n, 3)) * 1e3, "g_u0": rng.random(n) * 30,
           "g_dudt0": rng.normal(size=n) * 100, "g_h0": rng.random(n) + 0.01,
           "g_divv0": rng.normal(size=n) * 5,
           "g_tstart": rng.integers(0, 1 << 20, size=n).astype(np.int64)}
    tick, dtick = 1 << 20, 0.1 / (1 << 24)
    tau = (tick - mem["g_tstart"]) * dtick
    t2 = tau[:, None]
    want = (mem["g_pos0"] + mem["g_vel0"] * t2 + 0.5 * mem["g_acc0"] * t2 * t2,
            mem["g_vel0"] + mem["g_acc0"] * t2, mem["g_u0"] + mem["g_dudt0"] * tau,
            mem["g_h0"] * np.exp(mem["g_divv0"] * tau / 3.0))
    got = predict_gas(mem, tick, dtick)
    for name, a, b in zip(("pos", "vel", "u", "h"), got, want):
        assert a.shape == b.shape
        if name == "h":   # exp: libm's in C, numpy's own SIMD exp on some CPUs
            np.testing.assert_allclose(a, b, rtol=4e-16, atol=0)
        else:
            assert np.array_equal(a, b), name
    # a particle at the start of its step is not moved
    mem["g_tstart"][:] = tick
    pos, vel, u, h = predict_gas(mem, tick, dtick)
    assert np.array_equal(pos, mem["g_pos0"]) and np.array_equal(h, mem["g_h0"])
