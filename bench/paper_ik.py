"""The paper's IK methods (Sec. 3.4) over their ranges, against the exact solvers.

Run: ``/tmp/venv/bin/python bench/paper_ik.py``. Deterministic (fixed seeds); plain tables.
Every error is from an independent ``kinematics.forward`` of the returned joints.
"""

from __future__ import annotations

import numpy as np

from hrsa_cam import ik
from hrsa_cam import kinematics as kin
from hrsa_cam.geometry import rotation_angle
from hrsa_cam.ik import paper as ik_paper

HALF = np.pi / 2
S = 100.0
#: Start pose of the Fig. 8 line (the paper does not give its own), rad, and the base axis
#: the line runs along: chosen so that the whole line is reachable at fixed orientation.
FIG8_START = (0.3, 0.95, 0.66, -0.66, -0.48, 0.9)
FIG8_AXIS = 1


def two_dof_table() -> None:
    print("## 2 DoF, Eqs. 21-26 (Taylor quartic) vs the exact closed form, qd3 = 0.4 rad")
    print(
        f"{'qb3 rad':>8s} {'Eq.24 root':>11s} {'bend err mrad':>14s} {'tip err mm':>11s} "
        f"{'paper solve mm':>15s} {'exact solve mm':>15s}"
    )
    for qb in (0.05, 0.25, 0.5, 0.75, 1.0, 1.25, 1.4, 1.5, 1.55, HALF):
        q = np.array([0.0, 0.0, 0.0, 0.0, 0.4, qb])
        T = kin.forward(q)
        # Sections 1 and 2 straight: section 3's base is 2 S up the z axis.
        qd_t, qb_t = ik_paper.two_dof(T[:3, 3] - [0.0, 0.0, 2 * S], S)
        tip = kin.forward(np.array([0, 0, 0, 0, float(qd_t), float(qb_t)]))[:3, 3]
        rp = ik.solve(T, 2, method="paper")
        re = ik.solve(T, 2)
        print(
            f"{qb:8.4f} {float(qb_t):11.6f} {1e3 * abs(float(qb_t) - qb):14.4f} "
            f"{np.linalg.norm(tip - T[:3, 3]):11.5f} {float(rp.position_error):15.3e} "
            f"{float(re.position_error):15.3e}"
        )
    print(
        "(the paper solve clips the Eq. 24 root to the +-pi/2 limit, which at pi/2 hides "
        "the error; the root column is unclipped)"
    )
    print()


def kappa_tables() -> None:
    print("## 4 DoF: kappa of Eq. 36 against Table I")
    dev = [abs(float(ik_paper.kappa_eq36(c)) - k) for c, k in ik_paper.TABLE_I]
    print(
        f"max |Eq.36 - Table I| over Table I's c: {max(dev):.2e} "
        f"(at c = {ik_paper.TABLE_I[int(np.argmax(dev))][0]:+.1f})"
    )
    print("kappa that makes Eq. 35 exact, qb2 / alpha, for in-plane bends (qd2 = qd3 = 0):")
    print(
        f"{'c':>5s} "
        + " ".join(f"{'qb2=' + format(b, '.2f'):>10s}" for b in (0.05, 0.5, 1.0, 1.4))
        + f" {'Table I':>9s} {'Eq.36':>8s} {'4/(3+c)':>8s}"
    )
    for c in (1.0, 0.5, 0.1, -0.5, -1.0):
        row = []
        for qb2 in (0.05, 0.5, 1.0, 1.4):
            T = kin.forward(np.array([0, 0, 0, qb2, 0, c * qb2]))
            P = T[:3, 3] - [0.0, 0.0, S]  # relative to section 2's base
            v2 = np.linalg.norm(P)
            v3 = np.sqrt(P[0] ** 2 + P[1] ** 2 + (P[2] - S) ** 2)
            alpha = np.arccos((v2**2 + S**2 - v3**2) / (2 * S * v2))
            row.append(qb2 / alpha)
        kt = dict(ik_paper.TABLE_I)[c]
        print(
            f"{c:5.1f} "
            + " ".join(f"{k:10.4f}" for k in row)
            + f" {kt:9.4f} {float(ik_paper.kappa_eq36(c)):8.4f} {4 / (3 + c):8.4f}"
        )
    print()
    print("## 4 DoF, Eqs. 27-37 over random targets (section 1 straight), vs the exact solver")
    print(
        f"{'targets':28s} {'n':>5s} {'paper p50 mm':>13s} {'p90 mm':>9s} {'max mm':>9s} "
        f"{'paper ok':>9s} {'exact ok':>9s} {'exact max mm':>13s}"
    )
    rng = np.random.default_rng(4)
    n = 2000
    for label, planar, in_table in (
        ("in one plane, |c| <= 1", True, True),
        ("in one plane (qd2 = qd3)", True, False),
        ("general (any qd2, qd3)", False, False),
    ):
        q = np.zeros((n, 6))
        q[:, 2:] = rng.uniform(-HALF, HALF, size=(n, 4))
        if planar:
            q[:, 4] = q[:, 2]
        if in_table:
            # Table I's range of the constraint: qb3 = c qb2 with -1 <= c <= 1.
            q[:, 5] = rng.uniform(-1.0, 1.0, size=n) * q[:, 3]
        T = kin.forward(q)
        rp = ik.solve(T, 4, method="paper")
        re = ik.solve(T, 4)
        p = np.percentile(rp.position_error, [50, 90, 100])
        print(
            f"{label:28s} {n:5d} {p[0]:13.3f} {p[1]:9.3f} {p[2]:9.3f} "
            f"{100 * rp.success.mean():8.2f}% {100 * re.success.mean():8.2f}% "
            f"{re.position_error.max():13.2e}"
        )
    print()


def eq38_tables() -> None:
    print(
        "## 6 DoF, Eq. 38 (resolved rate, J^-1, best dt of 1, 1/2 ... 1/1024 or 0), "
        "up to 100 iterations"
    )
    rng = np.random.default_rng(5)
    n = 300
    print(f"{'targets':40s} {'jacobian':>9s} {'solved':>8s} {'p50 err mm':>11s} {'p50 iters':>10s}")
    start = np.array(ik_paper.PAPER_START)
    cases = {
        "random in the limits, from PAPER_START": rng.uniform(-HALF, HALF, size=(n, 6)),
        "near PAPER_START (sigma 0.1 rad)": start + rng.normal(0, 0.1, size=(n, 6)),
    }
    for qb in (1e-1, 1e-2, 1e-3, 1e-6):
        q = start + rng.normal(0, 0.05, size=(n, 6))
        q[:, 3] = qb  # section 2 almost straight
        cases[f"near start, qb2 = {qb:g} rad"] = q
    for label, q in cases.items():
        T = kin.forward(np.clip(q, -HALF, HALF))
        for jac in ("paper", "exact"):
            qq, it = ik_paper.resolved_rate(T, start, jacobian=jac, max_iter=100)
            F = kin.forward(qq)
            e = np.linalg.norm(F[:, :3, 3] - T[:, :3, 3], axis=1)
            a = np.array([rotation_angle(T[i, :3, :3], F[i, :3, :3]) for i in range(n)])
            ok = (e <= 1e-6) & (a <= 1e-9)
            print(
                f"{label:40s} {jac:>9s} {100 * ok.mean():7.1f}% {np.median(e):11.3e} "
                f"{np.median(it):10.0f}"
            )
    res = ik.solve(
        kin.forward(np.clip(cases["random in the limits, from PAPER_START"], -HALF, HALF))
    )
    label = "same random targets, exact solve (cold)"
    print(
        f"{label:40s} {'-':>9s} {100 * res.success.mean():7.1f}% "
        f"{np.median(res.position_error):11.3e}"
    )
    print()


def eq38_convergence() -> None:
    print("## Eq. 38 convergence: median position error (mm) after k iterations, 300 targets")
    print("## near PAPER_START (sigma 0.1 rad); and why: the Eq. 42 column near a straight section")
    rng = np.random.default_rng(6)
    start = np.array(ik_paper.PAPER_START)
    T = kin.forward(np.clip(start + rng.normal(0, 0.1, size=(300, 6)), -HALF, HALF))
    ks = (0, 1, 2, 3, 5, 10, 20, 50, 100)
    print(f"{'jacobian':>9s} " + " ".join(f"{'k=' + str(k):>9s}" for k in ks))
    for jac in ("paper", "exact"):
        errs = []
        for k in ks:
            if k == 0:
                q = np.broadcast_to(start, (len(T), 6))
            else:
                q, _ = ik_paper.resolved_rate(T, start, jacobian=jac, max_iter=k)
            errs.append(np.median(np.linalg.norm(kin.forward(q)[:, :3, 3] - T[:, :3, 3], axis=1)))
        print(f"{jac:>9s} " + " ".join(f"{e:9.2e}" for e in errs))
    print(f"{'qb2 rad':>9s} {'|Eq.42 col| mm/rad':>19s} {'|exact col| mm/rad':>19s}")
    for qb in (0.5, 1e-1, 1e-2, 1e-3, 1e-6, 0.0):
        q = np.array([0.3, 0.4, 0.2, qb, -0.5, 0.6])
        cp = np.linalg.norm(kin.jacobian(q, method="paper")[:3, 3])
        ce = np.linalg.norm(kin.jacobian(q)[:3, 3])
        print(f"{qb:9.0e} {cp:19.4e} {ce:19.4e}")
    print()


def fig8() -> None:
    print("## Fig. 8: a 30 mm straight line at 6 DoF, fixed orientation, 301 points (0.1 mm)")
    q0 = np.array(FIG8_START)
    T0 = kin.forward(q0)
    s = np.linspace(0.0, 30.0, 301)
    line = np.repeat(T0[None], len(s), axis=0)
    line[:, FIG8_AXIS, 3] += s
    print(f"{'method':52s} {'max pos err um':>15s} {'max angle err rad':>18s} {'solved':>7s}")

    def report(label: str, q: np.ndarray) -> None:
        F = kin.forward(q)
        e = np.linalg.norm(F[:, :3, 3] - line[:, :3, 3], axis=1)
        a = rotation_angle(line[:, :3, :3], F[:, :3, :3])
        ok = (e <= 1e-6) & (a <= 1e-9)
        print(f"{label:52s} {1e3 * e.max():15.4f} {a.max():18.3e} {100 * ok.mean():6.1f}%")

    for jac in ("paper", "exact"):
        # Open loop, as Eq. 38 is written: q += J^-1 v_e dt with the line's velocity.
        q = np.empty((len(s), 6))
        q[0] = q0
        for k in range(1, len(s)):
            v = np.zeros(6)
            v[FIG8_AXIS] = s[k] - s[k - 1]
            q[k] = q[k - 1] + ik_paper.solve_or_pinv(kin.jacobian(q[k - 1], method=jac), v)
        report(f"Eq. 38 open loop (feed-forward), {jac} J", q)
    rp = ik.solve_path(line, method="paper", q_start=q0, max_iter=100)
    report("Eq. 38 iterated to tolerance per point, paper J", rp.q)
    qe, _ = ik_paper.resolved_rate(line, q0, jacobian="exact")
    report("Eq. 38 iterated to tolerance per point, exact J", qe)
    re = ik.solve_path(line, q_start=q0)
    report("exact solve_path (warm starts)", re.q)
    rc = ik.solve(line)
    report("exact solve (cold, batched)", rc.q)
    print("(the paper reports a maximum vertical error under 30 um)")


def main() -> None:
    print("# bench/paper_ik.py: the paper's IK methods against the exact solvers")
    print()
    two_dof_table()
    kappa_tables()
    eq38_tables()
    eq38_convergence()
    fig8()


if __name__ == "__main__":
    main()
