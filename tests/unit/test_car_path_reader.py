"""The recorded car path reader at scale (issue 13): the same spline and the same one-line errors
as before, from numpy's C reader and array operations (timings: benchmarks/car_path_scale.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_mock.car import ScenarioError
from sitl_mock.car_path import RecordedCarPath, load_car_path


def _write_rows(path, rows, header="t,x,y"):
    path.write_text(header + "\n" + "".join(f"{t!r},{x!r},{y!r}\n" for t, x, y in rows))
    return path


def _random_path(n=400, seed=3):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.01, 0.3, n))
    xy = np.cumsum(rng.normal(0.0, 0.1, (n, 2)), axis=0)
    return t, xy


def test_spline_is_the_natural_cubic_spline_through_the_samples():
    from scipy.interpolate import CubicSpline  # at use: not loaded by every xdist worker's collection
    t, xy = _random_path()
    path = RecordedCarPath(t, xy)
    ref = CubicSpline(t - t[0], xy, bc_type="natural")
    for tq in np.linspace(0.0, path.duration_s * 0.999, 257):
        s = path.state(float(tq))
        np.testing.assert_allclose(s.p_enu_m, ref(tq), atol=1e-9)
        np.testing.assert_allclose(s.v_enu_m_s, ref(tq, 1), atol=1e-8)
        np.testing.assert_allclose(s.a_enu_m_s2, ref(tq, 2), atol=1e-7)


def test_the_spline_solved_a_block_at_a_time_is_the_whole_spline(monkeypatch):
    from scipy.interpolate import CubicSpline  # at use: not loaded by every xdist worker's collection
    # Spacings from 0.1 ms to 10 s next to each other and stops across block edges: the blocks'
    # cut-off margins must still give the spline through all the samples, the same headings held
    # through the stops, and the same top speed.
    rng = np.random.default_rng(9)
    n = 1500
    t = np.concatenate([[0.0], np.cumsum(10.0 ** rng.uniform(-4.0, 1.0, n - 1))])
    xy = np.cumsum(rng.normal(0.0, 0.1, (n, 2)), axis=0)
    xy[:40] = xy[40]
    xy[300:700] = xy[300]
    whole = RecordedCarPath(t, xy)
    assert whole._n_blocks() == 1
    monkeypatch.setattr("sitl_mock.car_path._BLOCK_KNOTS", 64)
    blocks = RecordedCarPath(t, xy)
    assert blocks._n_blocks() == 24
    ref = CubicSpline(t, xy, bc_type="natural")
    for tq in np.sort(rng.uniform(0.0, t[-1], 500)):
        s, w = blocks.state(float(tq)), whole.state(float(tq))
        scale = 1.0 + np.abs(ref(tq, 2)).max()
        np.testing.assert_allclose(s.p_enu_m, ref(tq), atol=1e-9)
        np.testing.assert_allclose(s.a_enu_m_s2, ref(tq, 2), atol=1e-11 * scale)
        np.testing.assert_allclose(s.v_enu_m_s, w.v_enu_m_s, rtol=0, atol=1e-12)
        assert s.heading_rad == pytest.approx(w.heading_rad, abs=1e-12)
    assert [blocks._knot_heading(i) for i in range(0, n, 7)] == pytest.approx(
        [whole._knot_heading(i) for i in range(0, n, 7)], abs=1e-12)
    assert blocks.speed_max_m_s == pytest.approx(whole.speed_max_m_s, rel=1e-12)


def test_top_speed_is_the_splines_to_within_a_percent():
    from scipy.interpolate import CubicSpline  # at use: not loaded by every xdist worker's collection
    t, xy = _random_path()
    path = RecordedCarPath(t, xy)
    ref = CubicSpline(t - t[0], xy, bc_type="natural")
    v = ref(np.linspace(0.0, path.duration_s, 200_000), 1)
    assert path.speed_max_m_s == pytest.approx(float(np.max(np.hypot(v[:, 0], v[:, 1]))), rel=0.01)


def test_heading_is_held_through_a_stop_and_before_the_car_first_moves():
    t = np.arange(8.0)
    xy = np.array([[0, 0], [0, 0], [0, 0], [1, 1], [2, 2], [2, 2], [2, 2], [2, 2]], dtype=float)
    path = RecordedCarPath(t, xy)
    heading_knots = [path._knot_heading(i) for i in range(len(t))]
    assert np.all(np.isfinite(heading_knots))
    assert heading_knots[0] == heading_knots[int(np.argmax(np.hypot(*np.diff(xy, axis=0).T) > 0))]
    assert path.state(7.0).heading_rad == heading_knots[-1]


def test_fast_reader_and_row_by_row_reader_give_the_same_path(tmp_path):
    t, xy = _random_path(200)
    rows = list(zip(t.tolist(), xy[:, 0].tolist(), xy[:, 1].tolist()))
    fast = load_car_path(_write_rows(tmp_path / "plain.csv", rows))
    # Quoted cells and whitespace-only lines: numpy's reader refuses them, the csv module reads them.
    text = "t,x,y\n" + "".join(f'"{a!r}",{b!r},{c!r}\n' + (" , ,\n" if i % 50 == 0 else "")
                               for i, (a, b, c) in enumerate(rows))
    (tmp_path / "quoted.csv").write_text(text)
    slow = load_car_path(tmp_path / "quoted.csv")
    for tq in np.linspace(0.0, fast.duration_s, 97):
        np.testing.assert_array_equal(fast.state(float(tq)).p_enu_m, slow.state(float(tq)).p_enu_m)
    assert fast.speed_max_m_s == slow.speed_max_m_s


def test_a_long_path_is_read_whole_and_replayed_exactly(tmp_path):
    n = 100_000  # several reader blocks and array chunks
    t = np.arange(n) * 0.01
    rows = np.column_stack([t, 2.0 * np.cos(0.5 * t), 2.0 * np.sin(0.5 * t)])
    f = tmp_path / "long.csv"
    np.savetxt(f, rows, delimiter=",", header="t,x,y", comments="", fmt="%.6f")
    path = load_car_path(f)
    assert path.duration_s == pytest.approx(t[-1])
    assert path.speed_max_m_s == pytest.approx(1.0, abs=1e-3)
    for tq in (0.5, 123.456, 987.654):
        assert np.allclose(path.state(tq).p_enu_m, [2.0 * math.cos(0.5 * tq), 2.0 * math.sin(0.5 * tq)], atol=1e-5)


@pytest.mark.parametrize(
    "bad_row, match",
    [
        ("7.5,abc,1", r"line 20002: expected numbers in t, x, y, got \['7.5', 'abc', '1'\]"),
        ("7.5,1", r"line 20002: expected numbers"),
        ("7.5,nan,1", r"line 20002: values must be finite"),
        ("0.1,1,1", r"line 20002: t = 0.1 is not after the previous t = .* \(line 20001\); t must increase strictly"),
    ],
)
def test_a_bad_row_deep_in_a_big_file_is_one_line_naming_its_line(tmp_path, bad_row, match):
    lines = ["t,x,y"] + [f"{i * 1e-3:.3f},0,0" for i in range(20_000)]
    lines.insert(20_001, bad_row)  # line numbers count from 1 with the header: this is line 20002
    f = tmp_path / "big.csv"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(ScenarioError, match=match) as err:
        load_car_path(f)
    assert "\n" not in str(err.value)


def test_blank_lines_do_not_shift_the_line_an_error_names(tmp_path):
    f = tmp_path / "gaps.csv"
    f.write_text("\nt,x,y\n0,0,0\n\n1,1,1\n2,x,2\n")
    with pytest.raises(ScenarioError, match="line 6: expected numbers"):
        load_car_path(f)


# ------------------------------------------------------------------ the decimal parser (issue 13: 2 M rows in < 5 s)
def _cells(rng, n):
    """Cells as loggers and people write them: %.Nf at many magnitudes, signs, and the odd ones."""
    out = []
    for _ in range(n):
        k = int(rng.integers(0, 9))
        v = float(rng.normal(0.0, 10.0 ** rng.integers(-3, 9)))
        out.append(f"{v:.{k}f}")
    out += ["0", "-0", "+7", "1.", ".5", "-.5", "+.25", "-0.000", "007.50", "12345678.1234567",
            "99999999.9999999", "123456789.5", "0.1234567890123456789", "1e-05", "-2.5E+3", "1_000",
            "3.141592653589793", "-123456789012345678", " 4.5", "6.25 "]
    return out


def test_decimal_cells_are_exactly_what_float_reads(tmp_path):
    from sitl_mock.car_path import _decimal_block

    cells = _cells(np.random.default_rng(11), 6000)
    cells += [""] * (-len(cells) % 3)
    cells = [c or "0" for c in cells]
    block = "".join(f"{a},{b},{c}\n" for a, b, c in zip(cells[0::3], cells[1::3], cells[2::3])).encode()
    got = _decimal_block(block, 3, [0, 1, 2])
    want = np.array([float(c) for c in cells]).reshape(-1, 3)
    np.testing.assert_array_equal(got, want)
    assert np.array_equal(np.signbit(got), np.signbit(want))  # -0 stays -0.0


@pytest.mark.parametrize("cell", ["1.2.3", "12-3", "--1", "-", ".", "", "1,5", '"1.5"', "0x10", "1\r2", "abc"])
def test_a_cell_float_would_refuse_or_a_misshapen_line_is_left_to_the_general_readers(cell):
    from sitl_mock.car_path import _decimal_block

    block = f"0.1,2.000,3.5\n0.2,{cell},4.25\n".encode()
    assert _decimal_block(block, 3, [0, 1, 2]) is None


def _slow_load(path, monkeypatch):
    import sitl_mock.car_path as cp

    with monkeypatch.context() as m:
        m.setattr(cp, "_decimal_values", lambda *a: None)
        m.setattr(cp, "_fast_values", lambda *a: None)
        return cp.load_car_path(path)


def _same(a, b):
    np.testing.assert_array_equal(a._t, b._t)
    np.testing.assert_array_equal(a._p, b._p)


@pytest.mark.parametrize("block_bytes", [40, 1 << 20])  # 40: some lines longer than a block
def test_the_decimal_reader_reads_what_the_row_by_row_reader_reads_across_block_edges(tmp_path, monkeypatch,
                                                                                      block_bytes):
    import sitl_mock.car_path as cp

    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.001, 0.2, 800))
    xy = rng.normal(0.0, 50.0, (800, 2))
    text = "\n\nspeed,t,note,y,x\n" + "".join(
        f"{i % 7},{a:.3f},{'fix' if i % 2 else 'rtk'},{c:.{i % 9}f},{b!r}\n" for i, (a, b, c) in
        enumerate(zip(t.tolist(), xy[:, 0].tolist(), xy[:, 1].tolist())))
    text = text.rstrip("\n")  # the last line without its newline
    files = {"lf": text, "crlf": text.replace("\n", "\r\n")}
    seen = []
    real = cp._decimal_block
    monkeypatch.setattr(cp, "_BLOCK_BYTES", block_bytes)
    monkeypatch.setattr(cp, "_decimal_block", lambda *a: seen.append(1) or real(*a))
    for name, body in files.items():
        f = tmp_path / f"{name}.csv"
        f.write_bytes(body.encode())
        seen.clear()
        monkeypatch.setattr(cp, "_fast_values", lambda *a: pytest.fail("the decimal reader gave up"))
        fast = cp.load_car_path(f)
        assert seen and len(fast._t) == 800
        slow = _slow_load(f, monkeypatch)
        _same(fast, slow)


def test_a_file_the_decimal_reader_declines_still_loads_the_same(tmp_path, monkeypatch):
    import sitl_mock.car_path as cp

    t, xy = _random_path(300)
    f = tmp_path / "sci.csv"
    # Every cell in scientific notation: more odd cells than the decimal reader takes per block.
    f.write_text("t,x,y\n" + "".join(f"{a:e},{b:e},{c:e}\n" for a, b, c in zip(t, xy[:, 0], xy[:, 1])))
    monkeypatch.setattr(cp, "_ODD_CELLS_MAX", 10)
    declined = []
    real = cp._decimal_values
    monkeypatch.setattr(cp, "_decimal_values", lambda *a: declined.append(real(*a)) or declined[-1])
    path = cp.load_car_path(f)
    assert declined == [None]
    _same(path, _slow_load(f, monkeypatch))


def test_a_lone_carriage_return_or_bad_utf8_goes_to_the_row_by_row_reader(tmp_path):
    from sitl_mock.car_path import _decimal_values

    f = tmp_path / "cr.csv"
    f.write_bytes(b"t,x,y\n0,0,0\n1,1,1\r2,2,2\n")
    assert _decimal_values(f, 1, [0, 1, 2], 3) is None
    g = tmp_path / "latin1.csv"
    g.write_bytes("t,x,y,who\n0,0,0,Jos\xe9\n1,1,1,a\n2,2,2,b\n".encode("latin-1"))
    assert _decimal_values(g, 1, [0, 1, 2], 4) is None
    with pytest.raises(ScenarioError, match="cannot read"):
        load_car_path(g)


def _long_circle(path, rows, rate_hz=10.0, bad_line=None, bad_cells="oops,0,0"):
    """A 1 m/s circle of ``rows`` rows (line 1 the header); ``bad_line`` replaced by ``bad_cells``."""
    lines = ["t,x,y"]
    for i in range(rows):
        t = i / rate_hz
        lines.append(f"{t:.3f},{2.0 * math.cos(0.5 * t):.6f},{2.0 * math.sin(0.5 * t):.6f}")
    if bad_line is not None:
        lines[bad_line - 1] = bad_cells
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("reader", ["decimal", "numpy", "row-by-row"])
def test_a_long_path_beyond_the_runs_end_is_checked_but_not_kept(tmp_path, monkeypatch, reader):
    import sitl_mock.car_path as cp

    monkeypatch.setattr(cp, "_BLOCK_KNOTS", 256)  # a small block: the cut is 256 + 128 + 1 knots
    if reader != "decimal":
        monkeypatch.setattr(cp, "_decimal_values", lambda *a: None)
    if reader == "row-by-row":
        monkeypatch.setattr(cp, "_fast_values", lambda *a: None)
    f = _long_circle(tmp_path / "long.csv", 5000)  # 500 s at 10 Hz
    whole = cp.load_car_path(f)
    cut = cp.load_car_path(f, keep_until_s=12.0)
    assert whole.rows_read == cut.rows_read == len(whole._t) == 5000
    assert len(cut._t) == 256 + 128 + 1 and cut.duration_s == pytest.approx(38.4)
    for tq in np.linspace(0.0, 12.0, 241):  # the run's car is the whole path's, bit for bit
        a, b = whole.state(float(tq)), cut.state(float(tq))
        assert np.array_equal(a.p_enu_m, b.p_enu_m) and np.array_equal(a.v_enu_m_s, b.v_enu_m_s)
        assert np.array_equal(a.a_enu_m_s2, b.a_enu_m_s2) and a.heading_rad == b.heading_rad
    # A path shorter than the cut is kept whole, the same arrays as without the cut.
    short = cp.load_car_path(f, keep_until_s=1000.0)
    assert np.array_equal(short._t, whole._t) and np.array_equal(short._p, whole._p)
    # A bad row far beyond the cut still fails the load, naming its line.
    bad = _long_circle(tmp_path / "bad.csv", 5000, bad_line=4321)
    with pytest.raises(ScenarioError, match="line 4321"):
        cp.load_car_path(bad, keep_until_s=12.0)
    late = _long_circle(tmp_path / "late.csv", 5000, bad_line=4000, bad_cells="1.0,0,0")  # t goes back
    with pytest.raises(ScenarioError, match="line 4000"):
        cp.load_car_path(late, keep_until_s=12.0)
    with pytest.raises(ScenarioError, match="keep_until_s"):
        cp.load_car_path(f, keep_until_s=math.nan)


def test_a_cut_path_holds_only_the_kept_rows_in_memory(tmp_path):
    import tracemalloc

    f = _long_circle(tmp_path / "long.csv", 200_000, rate_hz=1000.0)  # 200 s at 1 kHz: 4.8 MB of samples
    tracemalloc.start()
    try:
        cut = load_car_path(f, keep_until_s=12.0)
        cut_bytes = tracemalloc.get_traced_memory()[0]
        del cut
        tracemalloc.reset_peak()
        whole = load_car_path(f)
        whole_bytes = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert len(whole._t) == 200_000
    # Held after the load: t and x, y as float64 (24 bytes a knot) and the spline blocks solved for
    # the top speed (16 bytes a knot, the last 4 blocks kept): 8.0 MB for the whole path, 2.6 MB
    # for the 65 665 knots kept (two blocks).
    assert whole_bytes > 200_000 * 24 + 3 * 65_536 * 16
    assert cut_bytes < 65_665 * 24 + 2 * 65_537 * 16 + 100_000
