"""OpenSim .mot files (physmotion.io.mot) and ground reactions on our frames
(physmotion.datasets.forces).

Hand-read values are from the bundled force-plate trial (resources/grf/grf_walk.mot, a copy of
shared/data/grf), checked with awk: the right foot's vertical force ``ground_force_r_vy``
peaks at 943.380570 N at t = 0.8315 s, the left's at 931.070567 N at t = 1.4075 s; 4778 rows
at 2000 Hz from 0 to 2.3885 s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from physmotion.datasets import forces as gr
from physmotion.errors import InputError
from physmotion.io.mot import mot_text, read_mot, write_mot

GRF_MOT = Path(__file__).resolve().parents[1] / "resources" / "grf" / "grf_walk.mot"
FPS = 50.0


def test_bundled_file_header_and_peaks_read_by_hand():
    mot = read_mot(GRF_MOT)
    assert mot.name == "subject11_noload_free_trial03_ground_reaction"
    assert mot.header["version"] == "1" and not mot.in_degrees
    assert mot.n_rows == 4778 and len(mot.columns) == 19
    assert mot.columns[:4] == (
        "time",
        "ground_force_r_vx",
        "ground_force_r_vy",
        "ground_force_r_vz",
    )
    assert mot.times[0] == 0.0 and mot.times[-1] == 2.3885
    assert np.allclose(np.diff(mot.times), 0.0005)
    peaks = {"ground_force_r_vy": (943.380570, 0.8315), "ground_force_l_vy": (931.070567, 1.4075)}
    for col, (peak, at) in peaks.items():
        v = mot.column(col)
        assert v.max() == peak and mot.times[np.argmax(v)] == at
    groups = gr.force_groups(mot.columns, mot.path)
    assert [(g.label, g.foot) for g in groups] == [("ground_force_r", 1), ("ground_force_l", 0)]
    with pytest.raises(InputError, match="no column 'ground_force_x_vy'"):
        mot.column("ground_force_x_vy")


GOOD = "walk\nversion=1\nnRows=3\nnColumns=3\ninDegrees=no\nendheader\ntime\ta\tb\n"
ROWS = "0.0\t1\t2\n0.5\t3\t4\n1.0\t5\t6\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GOOD.replace("endheader\n", "") + ROWS, r"no 'endheader' line"),
        (GOOD.replace("nRows=3", "nRows=4") + ROWS, r"3 data rows, but .* nRows=4 \(line 3\)"),
        (GOOD.replace("nColumns=3", "nColumns=5") + ROWS, r"line 7: 3 column labels, .*=5"),
        (GOOD + ROWS.replace("0.5\t3\t4", "0.5\t3"), r"line 9: 2 fields, expected 3"),
        (GOOD + ROWS.replace("\t4\n", "\tfour\n"), r"line 9: field 'four' \(column 'b'\) is not"),
        (GOOD + ROWS.replace("1.0\t5", "0.5\t5"), r"line 10: time 0.5 s does not increase"),
        (GOOD.replace("nRows=3", "nRows=three") + ROWS, r"line 3: nRows='three' is not a whole"),
        (GOOD.replace("time\t", "t\t") + ROWS, r"line 7: the first column is 't', expected 'time'"),
        (GOOD.replace("nRows=3", "nRows=0"), r"no data rows"),
    ],
)  # fmt: skip
def test_header_errors_name_the_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.mot"
    path.write_text(text)
    with pytest.raises(InputError, match=r"bad\.mot.*" + message):
        read_mot(path)


def test_lenient_header_forms(tmp_path):
    """OpenSim 4 .sto: no bare name line but ``name=``, free text, no counts, blank lines."""
    text = (
        "version=3\nname=grf\nDataType=double\n\nUnits are S.I. units\nendheader\n"
        "time ground_force_vx\n\n0 1.5\n0.01 nan\n\n"
    )
    path = tmp_path / "ok.sto"
    path.write_text(text)
    mot = read_mot(path)
    assert mot.name == "grf" and mot.columns == ("time", "ground_force_vx")
    assert mot.data[0, 1] == 1.5 and np.isnan(mot.data[1, 1])
    read_mot(_write(tmp_path / "ok.mot", GOOD + ROWS))


def _write(path, text):
    path.write_text(text)
    return path


def test_write_read_round_trip_is_exact_and_atomic(tmp_path):
    rng = np.random.default_rng(0)
    data = rng.normal(0, 1, (50, 4)) * 10.0 ** rng.integers(-12, 12, (50, 4))
    data[:, 0] = np.cumsum(rng.uniform(1e-4, 1e-2, 50))
    data[3, 2] = np.nan
    cols = ["time", "ground_force_r_vx", "x", "y"]
    path = write_mot(tmp_path / "a.mot", cols, data, name="trial")
    mot = read_mot(path)
    assert mot.name == "trial" and mot.columns == tuple(cols)
    assert mot.header["nRows"] == "50" and mot.header["nColumns"] == "4"
    assert np.array_equal(mot.data, data, equal_nan=True)  # bit for bit
    bad = data.copy()
    bad[5, 0] = bad[4, 0]  # the writer refuses what the reader would
    with pytest.raises(ValueError, match="increase"):
        write_mot(tmp_path / "b.mot", cols, bad)
    with pytest.raises(ValueError, match="time"):
        mot_text(["t", "x", "y", "z"], data)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mot"]  # no partial files


# --- resampling -------------------------------------------------------------------------------


def _grid(t_end, fps=FPS, t0=0.0):
    """Output frames covering [t0, t_end]: the last frame's interval reaches past t_end."""
    return t0 + np.arange(int(np.floor((t_end - t0) * fps + 0.5)) + 1) / fps


def _covered(times, t_lo, t_hi):
    """Independent: [t - dt/2, t + dt/2] clipped to the span, uniform grid."""
    dt = times[1] - times[0]
    return np.clip(times + dt / 2, t_lo, t_hi) - np.clip(times - dt / 2, t_lo, t_hi)


def test_resampling_keeps_the_impulse_on_the_bundled_file():
    mot = read_mot(GRF_MOT)
    t = mot.times
    times = _grid(t[-1])
    assert times[-1] == 2.38 and times[-1] + 0.01 > t[-1]  # the frames cover the whole span
    feet = gr.measured_foot_forces(GRF_MOT, times, np.zeros((len(times), 2, 3)))
    assert feet.per_foot and feet.source_rate_hz == pytest.approx(2000.0)
    cov = _covered(times, t[0], t[-1])
    # world (x, y, z) = file (x, -z, y): vertical = file y, world y = -file z
    for foot, s in ((0, "l"), (1, "r")):
        for axis, col, sign in ((0, "vx", 1), (1, "vz", -1), (2, "vy", 1)):
            source = sign * np.trapezoid(mot.column(f"ground_force_{s}_{col}"), t)
            ours = np.sum(feet.force[:, foot, axis] * cov)
            assert ours == pytest.approx(source, rel=1e-12, abs=1e-9), (s, col)
    right_imp = np.trapezoid(mot.column("ground_force_r_vy"), t)
    left_imp = np.trapezoid(mot.column("ground_force_l_vy"), t)
    assert right_imp == pytest.approx(944.36573, abs=1e-4)  # N s, two right stances
    assert left_imp == pytest.approx(481.22084, abs=1e-4)  # one left stance
    # the resampled peak is a 20 ms mean around the 2000 Hz peak, a little under it
    k = np.argmax(feet.force[:, 1, 2])
    assert times[k] == 0.84 and 935.0 < feet.force[k, 1, 2] < 943.38057
    # frame 42 (t = 0.84 s), independently: the interval [0.83, 0.85] is on source samples
    sel = (t >= 0.83 - 1e-9) & (t <= 0.85 + 1e-9)
    fz = mot.column("ground_force_r_vy")[sel]
    fz_mean = np.trapezoid(fz, t[sel]) / 0.02
    assert feet.force[42, 1, 2] == pytest.approx(fz_mean, rel=1e-12)
    cop_x = np.trapezoid(fz * mot.column("ground_force_r_px")[sel], t[sel]) / (fz_mean * 0.02)
    cop_y = -np.trapezoid(fz * mot.column("ground_force_r_pz")[sel], t[sel]) / (fz_mean * 0.02)
    assert feet.cop[42, 1] == pytest.approx([cop_x, cop_y, 0.0], rel=1e-10, abs=1e-12)
    # the resampled wrench has the interval's mean moment about the origin
    cols = ["ground_force_r_" + c for c in ("vx", "vy", "vz", "px", "py", "pz")]
    c = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    f_w = np.stack([mot.column(n) for n in cols[:3]], 1)[sel] @ c.T
    p_w = np.stack([mot.column(n) for n in cols[3:]], 1)[sel] @ c.T
    tau_w = np.stack([mot.column(f"ground_torque_r_{a}") for a in "xyz"], 1)[sel] @ c.T
    m_mean = np.trapezoid(np.cross(p_w, f_w) + tau_w, t[sel], axis=0) / 0.02
    m_ours = np.cross(feet.cop[42, 1], feet.force[42, 1]) + feet.torque[42, 1]
    assert np.allclose(m_ours, m_mean, rtol=1e-10, atol=1e-9)
    assert feet.torque[42, 1, :2].tolist() == [0.0, 0.0]  # a free torque about the vertical
    # swing: no load, no CoP; outside the file: NaN
    swing = np.flatnonzero((times > 1.1) & (times < 1.3))
    assert (feet.force[swing, 1] == 0).all() and np.isnan(feet.cop[swing, 1]).all()
    assert (feet.torque[swing, 1] == 0).all()
    late = gr.measured_foot_forces(GRF_MOT, np.array([2.38, 2.40]), np.zeros((2, 2, 3)))
    assert np.isfinite(late.force[0]).all() and np.isnan(late.force[1]).all()


ADDBIO = ("ground_force_{s}", "ground_torque_{s}")
OPENCAP = ("{S}_ground_force", "{S}_ground_torque")


def _stance_file(path, t_end=1.2, t0=0.3, ts=0.6, peak=800.0, rate=2000.0, naming=ADDBIO):
    """A per-foot file, y up: the right foot's vertical force a half sine on [t0, t0 + ts],
    its CoP moving 0.2 m forward (file +x) during the stance; the left foot unloaded."""
    t = np.arange(round(t_end * rate) + 1) / rate
    phase = np.clip((t - t0) / ts, 0.0, 1.0)
    fy = np.where((t > t0) & (t < t0 + ts), peak * np.sin(np.pi * phase), 0.0)
    cols, blocks = ["time"], [t[:, None]]
    zeros = np.zeros_like(t)
    for side, on in (("r", 1.0), ("l", 0.0)):
        force, torque = (n.format(s=side, S=side.upper()) for n in naming)
        cols += [f"{force}_v{a}" for a in "xyz"] + [f"{force}_p{a}" for a in "xyz"]
        cols += [f"{torque}_{a}" for a in "xyz"]
        blocks += [np.stack([0.1 * fy * on, fy * on, zeros], 1)]
        blocks += [np.stack([0.1 + 0.2 * phase, zeros, zeros - 0.15], 1)]
        blocks += [np.stack([zeros, 0.01 * fy * on, zeros], 1)]
    write_mot(path, cols, np.concatenate(blocks, 1), name="half_sine")
    return path, t, fy


def test_resampling_keeps_the_impulse_of_a_half_sine_stance(tmp_path):
    """Impulse of A sin(pi (t - t0) / Ts) over the stance: 2 A Ts / pi, in closed form."""
    peak, ts = 800.0, 0.6
    path, t, fy = _stance_file(tmp_path / "stance.mot", peak=peak, ts=ts)
    exact = 2 * peak * ts / np.pi  # 305.58 N s
    for times in (_grid(1.2), _grid(1.2, fps=60.0), 0.0037 + _grid(1.19, fps=50.0)):
        feet = gr.measured_foot_forces(path, times, np.zeros((len(times), 2, 3)))
        cov = _covered(times, 0.0, 1.2)
        ok = np.isfinite(feet.force[:, 1, 2])
        assert np.sum(feet.force[ok, 1, 2] * cov[ok]) == pytest.approx(
            np.trapezoid(fy, t), rel=1e-12
        )
        assert np.sum(feet.force[ok, 1, 2] * cov[ok]) == pytest.approx(exact, rel=1e-5)
    # per frame: the mean over the frame's interval, not the value at its centre
    times = _grid(1.2)
    feet = gr.measured_foot_forces(path, times, np.zeros((len(times), 2, 3)))
    a = np.clip(times - 0.01, 0.3, 0.9)
    b = np.clip(times + 0.01, 0.3, 0.9)
    analytic = peak * ts / np.pi * (np.cos(np.pi * (a - 0.3) / ts) - np.cos(np.pi * (b - 0.3) / ts))
    analytic /= _covered(times, 0.0, 1.2)
    assert np.allclose(feet.force[:, 1, 2], analytic, atol=1e-3)
    point = np.interp(times, t, fy)
    assert np.abs(feet.force[:, 1, 2] - point).max() > 0.1  # point sampling would differ
    assert np.allclose(feet.force[:, 1, 0], 0.1 * feet.force[:, 1, 2])
    assert (feet.force[:, 0] == 0).all() and np.isnan(feet.cop[:, 0]).all()
    loaded = feet.force[:, 1, 2] >= gr.MIN_LOAD_N
    assert np.isnan(feet.cop[~loaded, 1]).all() and np.isfinite(feet.cop[loaded, 1]).all()


def test_y_up_to_z_up_conversion_by_hand(tmp_path):
    """Constant signals: resampling is the identity, the frame map is checked by hand."""
    t = np.array([0.0, 0.5, 1.0])
    row = [10.0, 700.0, -20.0, 500.0, 0.0, -300.0, 0.0, 3.0, 0.0]  # F (N), CoP (mm), torque
    data = np.column_stack([t, np.tile(row, (3, 1)), np.zeros((3, 9))])
    cols = ["time", *gr.foot_force_columns(1), *gr.foot_force_columns(0)]
    write_mot(tmp_path / "c.mot", cols, data)
    times = np.array([0.2, 0.4, 1.2])
    feet = gr.measured_foot_forces(
        tmp_path / "c.mot", times, np.zeros((3, 2, 3)), "y", ground_shift_m=0.05, cop_unit_m=0.001
    )
    # file (x, y, z), y up -> world (x, -z, y), z up; CoP mm -> m, then the ground shift
    assert np.allclose(feet.force[:2, 1], [10.0, 20.0, 700.0], rtol=1e-14)
    assert np.allclose(feet.cop[:2, 1], [0.5, 0.3, 0.05], rtol=1e-14)
    assert np.allclose(feet.torque[:2, 1], [0.0, 0.0, 3.0], rtol=1e-14)
    assert np.isnan(feet.force[2]).all() and np.isnan(feet.cop[2]).all()  # after the file
    assert np.isnan(feet.torque[2]).all()
    assert (feet.force[:2, 0] == 0).all() and np.isnan(feet.cop[:2, 0]).all()
    z_up = gr.measured_foot_forces(tmp_path / "c.mot", times, np.zeros((3, 2, 3)), "z")
    assert np.allclose(z_up.force[0, 1], [10.0, 700.0, -20.0])
    # the writer inverts the map (metres)
    first = gr.FootForces(feet.force[:2], feet.cop[:2], feet.torque[:2], True, 2.0)
    cols_out, rows = gr.foot_forces_table(first, times[:2], "y", 0.05)
    assert cols_out == cols[:1] + gr.foot_force_columns(0) + gr.foot_force_columns(1)
    assert np.allclose(rows[:, 10:19], [10.0, 700.0, -20.0, 0.5, 0.0, -0.3, 0.0, 3.0, 0.0])
    assert (rows[:, 4:10] == 0).all()  # the unloaded left foot: CoP and torque 0


def _plate_file(path, t, plates, prefixes=("", "1_")):
    """A per-plate file, y up (world x = file x, world y = -file z): each plate's vertical
    force (N) and its CoP (world x, y) per sample."""
    cols, blocks = ["time"], [t[:, None]]
    for pre, (fz, x, y) in zip(prefixes, plates, strict=True):
        cols += [f"{pre}ground_force_v{a}" for a in "xyz"] + [
            f"{pre}ground_force_p{a}" for a in "xyz"
        ]
        cols += [f"{pre}ground_torque_{a}" for a in "xyz"]
        z = np.zeros_like(t)
        blocks += [
            np.stack([z, fz, z], 1),
            np.stack([x, z, -y], 1),
            np.stack([z, 0.002 * fz, z], 1),
        ]
    write_mot(path, cols, np.concatenate(blocks, 1))
    return path


def test_plates_go_to_the_nearest_foot_per_frame(tmp_path):
    t = np.arange(0, 2.0001, 0.001)

    def step(lo, hi, f):
        return np.where((t >= lo - 1e-9) & (t <= hi + 1e-9), f, 0.0)

    # plate A (x = 0.2 m) under the left foot in [0, 0.5] s and under the right in [0.9, 1.2] s;
    # plate B (x = 0.8 m) under the right foot in [0.3, 0.8] s; in [1.4, 1.8] s the left foot
    # stands on both plates at once (CoPs x = 0.45 and 0.55, 300 N each); in [1.88, 1.92] s
    # plate A carries 100 N while no foot position is known
    both = (t >= 1.4) & (t <= 1.8)
    fa = step(0, 0.5, 600.0) + step(0.9, 1.2, 650.0) + step(1.4, 1.8, 300.0)
    fa += step(1.88, 1.92, 100.0)
    fb = step(0.3, 0.8, 500.0) + step(1.4, 1.8, 300.0)
    xa, xb = np.where(both, 0.45, 0.2), np.where(both, 0.55, 0.8)
    ya, yb = np.full_like(t, 0.1), np.full_like(t, 0.3)
    path = _plate_file(tmp_path / "plates.mot", t, [(fa, xa, ya), (fb, xb, yb)])
    times = _grid(2.0)
    feet_pos = np.zeros((len(times), 2, 3))
    feet_pos[:, 0] = [0.2, 0.1, 0.05]  # left foot on plate A ...
    feet_pos[:, 1] = [0.8, 0.3, 0.05]  # ... right foot on plate B
    swap = (times > 0.85) & (times < 1.25)
    feet_pos[swap] = [[1.5, 0.1, 0.05], [0.25, 0.1, 0.05]]  # the right foot onto plate A
    feet_pos[times > 1.35] = [[0.5, 0.2, 0.05], [2.0, 0.3, 0.05]]  # left between the plates
    unknown = np.isclose(times, 1.9)
    feet_pos[unknown] = np.nan
    feet = gr.measured_foot_forces(path, times, feet_pos)
    assert not feet.per_foot and feet.source_rate_hz == pytest.approx(1000.0)

    def at(s):
        return int(np.argmin(np.abs(times - s)))

    fz = feet.force[..., 2]
    assert fz[at(0.1)].tolist() == pytest.approx([600.0, 0.0])  # A -> left
    assert fz[at(0.4)].tolist() == pytest.approx([600.0, 500.0])  # A -> left, B -> right
    assert fz[at(0.7)].tolist() == pytest.approx([0.0, 500.0])
    assert np.isnan(feet.cop[at(0.7), 0]).all() and (feet.torque[at(0.7), 0] == 0).all()
    assert fz[at(1.0)].tolist() == pytest.approx([0.0, 650.0])  # A -> right now
    assert np.allclose(feet.cop[at(1.0), 1], [0.2, 0.1, 0.0])
    assert fz[at(1.6)].tolist() == pytest.approx([600.0, 0.0])  # both plates -> left
    assert np.allclose(feet.cop[at(1.6), 0], [0.5, 0.2, 0.0])  # their force-weighted CoP
    assert np.allclose(feet.torque[at(1.6), 0], [0.0, 0.0, 0.002 * 600.0])
    assert np.isnan(feet.force[unknown]).all() and np.isfinite(feet.force[~unknown]).all()
    # every plate's load is on a foot: the impulse is kept (less the unassignable frame's)
    cov = _covered(times, 0.0, 2.0)
    total = np.trapezoid(fa, t) + np.trapezoid(fb, t) - 100.0 * 0.02
    assert np.sum(fz[~unknown].sum(1) * cov[~unknown]) == pytest.approx(total, rel=1e-12)


def test_column_naming(tmp_path):
    path, _, _ = _stance_file(tmp_path / "opencap.mot", naming=OPENCAP)
    mot = read_mot(path)
    assert "R_ground_force_vy" in mot.columns and "L_ground_torque_x" in mot.columns
    times = _grid(1.2)
    a = gr.measured_foot_forces(path, times, np.zeros((len(times), 2, 3)))
    ref, _, _ = _stance_file(tmp_path / "addbio.mot")
    b = gr.measured_foot_forces(ref, times, np.zeros((len(times), 2, 3)))
    assert np.array_equal(a.force, b.force) and np.array_equal(a.cop, b.cop, equal_nan=True)

    def groups(cols):
        return gr.force_groups(["time", *cols], "x.mot")

    v, p = [f"v{a}" for a in "xyz"], [f"p{a}" for a in "xyz"]
    only_right = groups([f"ground_force_r_{k}" for k in v + p])
    assert only_right[0].foot == 1 and only_right[0].torque is None
    plates = groups([f"{pre}ground_force_{k}" for pre in ("", "1_", "2_") for k in v + p])
    assert [g.label for g in plates] == ["ground_force", "1_ground_force", "2_ground_force"]
    assert all(g.foot is None for g in plates)
    assert groups([f"ground_force_3_{k}" for k in v + p])[0].label == "ground_force_3"
    right = [f"ground_force_r_{k}" for k in v + p]
    bad = [
        ([f"ground_force_r_{k}" for k in v], r"ground_force_r has no column\(s\) ground_force_r_p"),
        ([f"ground_force_calcn_{k}" for k in v + p], r"'calcn' is neither a foot"),
        (right + [f"1_ground_force_{k}" for k in v + p], "mixes"),
        (right + [f"r_ground_force_{k}" for k in v + p], "more than one"),
        ([*right, "ground_torque_r_y"], "some torque columns"),
        (["ground_force_r_fy"], "not a naming we read"),
        (["force_y"], "no ground reaction columns"),
    ]  # fmt: skip
    for cols, message in bad:
        with pytest.raises(InputError, match=r"x\.mot.*" + message):
            groups(cols)
