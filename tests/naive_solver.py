"""Plain numpy reference of one solver substep: slow, loop-per-particle, obviously right.

It reads the model's solver-order arrays and repeats the method step by step with textbook
formulas (numpy matrices, ``np.linalg.solve``, brute-force O(N²) contact search), so the numba
kernels can be compared with it to round-off on small graphs. Only the rotation extraction is the
same algorithm (Müller et al. 2016) — it is compared with an SVD polar decomposition separately.
"""

from __future__ import annotations

import numpy as np

from opd_core.quaternion import quat_conjugate_np, quat_multiply_np, quat_to_matrix_np
from opd_core.solver.settings import compliance_ratio, damping_per_substep


def quat_exp(omega, h):
    w = np.linalg.norm(omega)
    if w == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[np.cos(0.5 * w * h)], np.sin(0.5 * w * h) * omega / w])


def extract_rotation(a, q, iterations):
    """Müller et al. 2016, Algorithm 1 (A scaled by its Frobenius norm)."""
    a = a / np.linalg.norm(a)
    q = q.copy()
    for _ in range(iterations):
        r = quat_to_matrix_np(q)
        omega = sum(np.cross(r[:, c], a[:, c]) for c in range(3))
        omega /= abs(sum(r[:, c] @ a[:, c] for c in range(3))) + 1e-9
        w = np.linalg.norm(omega)
        if w < 1e-9:
            break
        dq = np.concatenate([[np.cos(0.5 * w)], np.sin(0.5 * w) * omega / w])
        q = quat_multiply_np(dq, q)
        q /= np.linalg.norm(q)
    return q


def shape_matrix(q, radii):
    r = quat_to_matrix_np(q)
    return r @ np.diag(radii**2) @ r.T


def ellipsoid_moment(q, q_rest, radii, weight):
    """(w/5) R(q) diag(a², b², c²) R(q̄)ᵀ."""
    return weight / 5.0 * quat_to_matrix_np(q) @ np.diag(radii**2) @ quat_to_matrix_np(q_rest).T


def support_q(q, radii, n):
    """Support distance of an ellipsoid straight from its orientation: |D Rᵀ n|."""
    return float(np.linalg.norm(radii * (quat_to_matrix_np(q).T @ n)))


def hold(level, normal, k, other, d):
    """supports.hold_factor: how freely particle k moves along d against ``other``."""
    from opd_core.solver.supports import FREE_COS, HELD_COS

    if level is None or level[k] < 0:
        return 1.0
    if other >= 0 and 0 <= level[other] < level[k]:
        return 1.0
    c = -(normal[k] @ d)
    if c >= HELD_COS:
        return 0.0
    if c > FREE_COS:
        return (HELD_COS - c) / (HELD_COS - FREE_COS)
    return 1.0


def support(m, n):
    return float(np.sqrt(max(n @ m @ n, 0.0)))


def contact_normal(ma, mb, d, iterations=4):
    n = d / np.linalg.norm(d)
    for _ in range(iterations):
        k = ma / support(ma, n) + mb / support(mb, n)
        n = np.linalg.solve(k, d)
        n /= np.linalg.norm(n)
    return n


def face_blend(n, face_a, face_b):
    """The Minkowski normal n (a → b) leaned towards a's face normal and minus b's, each
    weighted by its agreement with n (1 within 20°, 0 beyond 40°, linear in the cosine), by
    the larger weight."""
    from opd_core.solver.pair_search import FACE_COS_FULL, FACE_COS_NONE

    def weight(f):
        if not f @ f > 0:
            return 0.0
        return min(1.0, max(0.0, (n @ f - FACE_COS_NONE) / (FACE_COS_FULL - FACE_COS_NONE)))

    wa, wb = weight(face_a), weight(-face_b)
    beta = max(wa, wb)
    if beta == 0.0:
        return n
    s = wa * face_a - wb * face_b
    blended = (1 - beta) * n + beta * s / np.linalg.norm(s)
    return blended / np.linalg.norm(blended)


class NaiveSolver:
    """Reference for :class:`opd_core.solver.Simulator` on the same model (solver order)."""

    def __init__(self, model, settings):
        self.model, self.s = model, settings
        self.h = 1.0 / (settings.fps * settings.substeps)
        self.beta = np.array([compliance_ratio(k, self.h, t) for k, t in
                                zip(model.stiffness_s, model.body_reference_step[model.body_s])])
        self.damp = np.array([0.0 if r else damping_per_substep(d, self.h, t, k) for d, r, t, k in
                              zip(model.body_damping, model.body_rigid, model.body_reference_step,
                                  model.body_stiffness)])
        self.rest_threshold = 2.0 * np.linalg.norm(settings.gravity) * self.h**2
        from opd_core.solver.contacts import SELF_RELAX, SELF_RELAX_STEP

        self.self_relax = 1.0 - (1.0 - SELF_RELAX) ** (self.h / SELF_RELAX_STEP)  # a rate

    # ---------------------------------------------------------------- pieces
    def members(self, k):
        md = self.model
        return [k] + list(md.nbr_idx_s[md.nbr_ptr_s[k]:md.nbr_ptr_s[k + 1]])

    def body_fit(self, p, dp, centre, quat, rigid, qp=None):
        """Weighted rigid fit of the rigid (or the soft) bodies: pinned particles, and for rigid
        bodies touching ones, weigh 1e6 × the body's mass."""
        from opd_core.solver.model import HEAVY
        from opd_core.solver.stages.soft import SOFT_PIN_WEIGHT

        md = self.model
        for b in range(md.body_count):
            if md.body_rigid[b] != rigid:
                continue
            idx = np.arange(md.body_ptr_s[b], md.body_ptr_s[b + 1])
            heavy = md.pinned_s[idx] | (np.any(dp[idx] != 0.0, axis=1) if rigid else False)
            w = np.where(heavy, (HEAVY if rigid else SOFT_PIN_WEIGHT) * md.body_mass[b], md.m_s[idx])
            t0 = centre[b].copy()  # relative to the last pose, as the numba sums (round-off)
            target = (p[idx] - t0) + dp[idx]
            rel = md.rest_rel_s[idx]
            c = (w[:, None] * target).sum(0) / w.sum()
            cb = (w[:, None] * rel).sum(0) / w.sum()
            a = ((w[:, None, None] * (target - c)[:, :, None] * (rel - cb)[:, None, :])).sum(0)
            if rigid:  # every particle of the body turns with it: Σ_j (m_j/5) R₀ R̄_j D_j² R̄_jᵀ
                r0 = quat_to_matrix_np(quat[b])
                a = a + sum(r0 @ ellipsoid_moment(md.q_rest_s[i], md.q_rest_s[i], md.radii_s[i], md.m_s[i])
                            for i in idx)
            else:  # a soft body's particles with their own current rotations
                a = a + sum(ellipsoid_moment(qp[i], md.q_rest_s[i], md.radii_s[i], md.m_s[i]) for i in idx)
            from opd_core.solver.stages.soft import BODY_ROTATION_ITERATIONS

            sweeps = self.s.rotation_iterations * (1 if rigid else BODY_ROTATION_ITERATIONS)
            quat[b] = extract_rotation(a, quat[b], sweeps)
            centre[b] = t0 + (c - quat_to_matrix_np(quat[b]) @ cb)

    def rigid_fit(self, p, qp, dp, centre, quat, contacts=None):
        md = self.model
        self.body_fit(p, dp, centre, quat, True)
        if contacts is not None:
            self.rigid_contacts(p, qp, *contacts)
            pairs = contacts[-1]
            push = {}  # the opposite impulse on each soft partner, kept out of the ground
            for (i, row), imp in self._row_impulse.items():
                j = pairs[i][row - 2][0]
                if md.contact_w_s[j] > 0:
                    push[j] = push.get(j, np.zeros(3)) - md.contact_w_s[j] * imp
            for j in sorted(push):
                p[j] += self.keep_out(p, qp, j, push[j])
        for i in range(md.particle_count):
            if md.rigid_s[i]:
                b = md.body_s[i]
                p[i] = centre[b] + quat_to_matrix_np(quat[b]) @ md.rest_rel_s[i]
                qp[i] = quat_multiply_np(quat[b], md.q_rest_s[i])

    # ------------------------------------------------ rigid bodies' contacts, at body level
    def _rows(self, i, pairs, p):
        """(row, n, level, w_other, j, μ_s, μ_k, e) of particle i's contacts (rigid_contacts)."""
        md = self.model
        rows = []
        if md.uses_ground:
            gr = md.ground
            nrm = np.asarray(gr.normal)
            rows.append((0, nrm, gr.height + support(self._shapes[i], nrm), 0.0, -1,
                         0.5 * (md.mu_s_s[i] + gr.static_friction),
                         0.5 * (md.mu_k_s[i] + gr.dynamic_friction), 0.5 * (md.bounce_s[i] + gr.bounce)))
        for c, (j, nrm, hs) in enumerate(pairs[i] if pairs is not None else []):
            if md.body_s[j] == md.body_s[i]:
                continue
            rows.append((2 + c, nrm, nrm @ p[j] + hs, md.contact_w_s[j], j,
                         0.5 * (md.mu_s_s[i] + md.mu_s_s[j]), 0.5 * (md.mu_k_s[i] + md.mu_k_s[j]),
                         0.5 * (md.bounce_s[i] + md.bounce_s[j])))
        return rows

    def _lever(self, b, i, centre, quat, nrm):
        md = self.model
        c = centre[b] + quat_to_matrix_np(quat[b]) @ md.rest_rel_s[i]
        sup = support(self._shapes[i], nrm)
        return c - self._shapes[i] @ nrm / sup - centre[b], c

    def _inv_inertia(self, b, quat):
        r = quat_to_matrix_np(quat[b])
        return r @ self.model.body_inv_inertia[b] @ r.T

    def _w(self, b, inv_i, r, u):
        k = np.cross(r, u)
        return 1.0 / self.model.body_mass[b] + k @ inv_i @ k

    def _apply(self, b, centre, quat, impulse, moment, inv_i):
        md = self.model
        centre[b] += impulse / md.body_mass[b]
        theta = inv_i @ moment
        dq = quat_multiply_np(np.concatenate([[0.0], theta]), quat[b])
        quat[b] = (quat[b] + 0.5 * dq) / np.linalg.norm(quat[b] + 0.5 * dq)

    def rigid_contacts(self, p, qp, x, v, centre, quat, t0, q0, pre_v, pre_w, lam, pairs):
        """Jacobi passes of normal and static-friction corrections (rigid_contacts); between
        passes every rigid particle moves to its body's new pose."""
        from opd_core.solver.stages.rigid import (MAX_RIGID_POSITION_SWEEPS, RIGID_POSITION_SWEEPS,
                                                  RIGID_SWEEP_TOLERANCE)

        md = self.model
        tolerance = RIGID_SWEEP_TOLERANCE * float(md.bound_s.mean())
        rest_speed = 2.0 * np.linalg.norm(self.s.gravity) * self.h
        # impulses each body took from its soft partners' rows in this iteration: the partner
        # counts as displaced by −w_j × that, and moves there afterwards (soft_partner_pushes)
        g_imp = self._row_impulse = {}
        for sweep in range(MAX_RIGID_POSITION_SWEEPS):
            deepest = 0.0  # before this pass's corrections; the passes go on while it is large
            for b in range(md.body_count):
                if not md.body_unpinned_rigid[b]:
                    continue
                idx = range(md.body_ptr_s[b], md.body_ptr_s[b + 1])
                inv_i = self._inv_inertia(b, quat)
                found = []
                for i in idx:
                    for row, nrm, level, w_o, j, _ms, _mk, _e in self._rows(i, pairs, p):
                        r, c = self._lever(b, i, centre, quat, nrm)
                        pen = level - nrm @ c
                        if j >= 0 and md.soft_s[j]:
                            pen -= w_o * (nrm @ g_imp.get((i, row), np.zeros(3)))
                            old = pairs[i][row - 2][2] - nrm @ (x[i] - x[j])
                            if old > 0:
                                pen -= (1.0 - self.self_relax) * old
                        held = free = 1.0
                        if pen > 0:
                            if j >= 0 and md.soft_s[j]:
                                # what carries the partner (or the body's particle) holds it
                                held = hold(self.levels_, self.normals_, j, -1, -nrm)
                                free = hold(self.levels_, self.normals_, i, j, nrm)
                                w_o = w_o * held
                                self._row_held[(i, row)] = held
                            if j >= 0 and not md.soft_s[j] and md.body_unpinned_rigid[md.body_s[j]]:
                                # the partner body's generalized inverse mass at the contact
                                # point, with its rotation at the substep's start
                                bo = md.body_s[j]
                                rot_o = quat_to_matrix_np(q0[bo])
                                ro = (r + centre[b]) - (p[j] - rot_o @ md.rest_rel_s[j])
                                k = np.cross(ro, nrm)
                                w_o = 1.0 / md.body_mass[bo] + k @ (rot_o @ md.body_inv_inertia[bo] @ rot_o.T) @ k
                            found.append((i, row, pen, r, nrm, w_o, held, free))
                            deepest = max(deepest, pen)
                if not found:
                    continue
                count = len(found)  # the body's mass split over its contacts
                solved = []
                for i, row, pen, r, nrm, w_o, held, free in found:
                    w_sum = free * count * self._w(b, inv_i, r, nrm) + w_o
                    if w_sum == 0.0:
                        continue  # both held: nothing moves
                    solved.append((i, row, pen / w_sum, r, nrm, held, free))
                impulse = sum((free * dl * nrm for _i, _row, dl, _r, nrm, _h, free in solved),
                              np.zeros(3))
                moment = sum((np.cross(r, free * dl * nrm) for _i, _row, dl, r, nrm, _h, free
                              in solved), np.zeros(3))
                soft = [(free * dl * nrm, r) for i, row, dl, r, nrm, held, free in solved
                        if row >= 2 and md.soft_s[pairs[i][row - 2][0]] and held == 1.0]
                if soft:
                    self._soft_push[b, :3] += sum(f for f, _r in soft) / md.body_mass[b]
                    self._soft_push[b, 3:] += inv_i @ sum(np.cross(r, f) for f, r in soft)
                self._apply(b, centre, quat, impulse, moment, inv_i)
                for i, row, dl, _r, nrm, held, _free in solved:
                    lam[i, row] += dl
                    if row >= 2 and md.soft_s[pairs[i][row - 2][0]]:
                        g_imp[(i, row)] = g_imp.get((i, row), np.zeros(3)) + held * dl * nrm
                inv_i = self._inv_inertia(b, quat)
                rot, rot0 = quat_to_matrix_np(quat[b]), quat_to_matrix_np(q0[b])
                eligible = []
                for i in idx:
                    for row, nrm, _level, w_o, j, mu_s, mu_k, _e in self._rows(i, pairs, p):
                        soft_row = j >= 0 and md.soft_s[j]
                        if lam[i, row] > 0 and (mu_s > 0 or (soft_row and mu_k > 0)):
                            eligible.append((i, row, nrm, w_o, j, mu_s, mu_k, soft_row))
                held = []  # the rows whose slip is within μ_s × their λ (mass split by count)
                for i, row, nrm, w_o, j, mu_s, mu_k, soft_row in eligible:
                    r, _c = self._lever(b, i, centre, quat, nrm)
                    rel = pre_v[b] + np.cross(pre_w[b], r) - (v[j] if j >= 0 else 0.0)
                    if not soft_row and nrm @ rel < -rest_speed:
                        continue  # an impact: its friction is the velocity pass's
                    disp = centre[b] + r - (t0[b] + rot0 @ rot.T @ r)
                    if j >= 0:
                        shift = -w_o * g_imp.get((i, row), np.zeros(3)) if soft_row else 0.0
                        disp = disp - (p[j] + shift - x[j])
                    tan = disp - (disp @ nrm) * nrm
                    t = np.linalg.norm(tan)
                    if t == 0:
                        continue
                    u = tan / t
                    w = self._w(b, inv_i, r, u)
                    if soft_row or t / (w + w_o) < mu_s * count * lam[i, row]:
                        held.append((i, row, w_o, mu_s, mu_k, soft_row, r, u, t, w))
                fric = []
                for i, row, w_o, mu_s, mu_k, soft_row, r, u, t, w in held:
                    dlt = t / (len(held) * w + w_o)
                    if soft_row and not dlt < mu_s * lam[i, row]:
                        dlt = min(mu_k * lam[i, row], dlt)  # dynamic, soft partners
                    fric.append((-dlt * u, r, soft_row, i, row))
                if fric:
                    soft = [(f, r) for f, r, sr, _i, _row in fric if sr]
                    if soft:
                        self._soft_push[b, :3] += sum(f for f, _r in soft) / md.body_mass[b]
                        self._soft_push[b, 3:] += inv_i @ sum(np.cross(r, f) for f, r in soft)
                    self._apply(b, centre, quat, sum(f for f, _r, _s, _i, _w in fric),
                                sum(np.cross(r, f) for f, r, _s, _i, _w in fric), inv_i)
                    for f, _r, sr, i, row in fric:
                        if sr:
                            g_imp[(i, row)] = g_imp.get((i, row), np.zeros(3)) + f
            if md.uses_inter_body:
                for i in range(md.particle_count):
                    if md.unpinned_rigid_s[i]:
                        b = md.body_s[i]
                        p[i] = centre[b] + quat_to_matrix_np(quat[b]) @ md.rest_rel_s[i]
                        qp[i] = quat_multiply_np(quat[b], md.q_rest_s[i])
            if sweep + 1 >= RIGID_POSITION_SWEEPS and not deepest > tolerance:
                break
        if md.uses_inter_body:
            self._levels = self.levels(lam, pairs)
            self.shock_positions(p, qp, centre, quat, pairs)

    def levels(self, lam, pairs):
        """Stack levels of the rigid bodies (rigid_contacts.rigid_levels)."""
        md = self.model
        lev = np.full(md.body_count, -1)
        for b in range(md.body_count):
            if not md.body_unpinned_rigid[b]:
                continue
            for i in range(md.body_ptr_s[b], md.body_ptr_s[b + 1]):
                if lam[i, 0] > 0:
                    lev[b] = 0
                for c, (j, _n, _h) in enumerate(pairs[i] if pairs is not None else []):
                    static = not md.soft_s[j] and md.contact_w_s[j] == 0
                    held = md.soft_s[j] and self._row_held.get((i, 2 + c), 1.0) < 1.0
                    if lam[i, 2 + c] > 0 and (static or held):
                        lev[b] = 0
        changed = True
        while changed:
            changed = False
            for b in range(md.body_count):
                if lev[b] < 0:
                    continue
                for i in range(md.body_ptr_s[b], md.body_ptr_s[b + 1]):
                    for c, (j, _n, _h) in enumerate(pairs[i] if pairs is not None else []):
                        bo = md.body_s[j]
                        if not md.body_unpinned_rigid[bo] or bo == b:
                            continue
                        mirror = [m for m, (k, _n2, _h2) in enumerate(pairs[j]) if k == i]
                        closed = lam[i, 2 + c] > 0 or bool(mirror and lam[j, 2 + mirror[0]] > 0)
                        if closed and (lev[bo] < 0 or lev[bo] > lev[b] + 1):
                            lev[bo] = lev[b] + 1
                            changed = True
        return lev

    def shock_positions(self, p, qp, centre, quat, pairs):
        """Bottom up, each body pushed out of the static supports and the bodies below it."""
        from opd_core.solver.stages.rigid import SHOCK_SWEEPS

        md, lev = self.model, self._levels
        top = int(lev.max()) if len(lev) else 0
        if top <= 0:
            return
        for level in range(top + 1):
            for b in range(md.body_count):
                if lev[b] != level:
                    continue
                idx = range(md.body_ptr_s[b], md.body_ptr_s[b + 1])
                for _sweep in range(SHOCK_SWEEPS):
                    inv_i = self._inv_inertia(b, quat)
                    found = []
                    for i in idx:
                        for row, nrm, level_, _w, j, _ms, _mk, _e in self._rows(i, pairs, p):
                            if j >= 0:
                                bo = md.body_s[j]
                                if md.soft_s[j]:
                                    continue
                                if md.body_unpinned_rigid[bo] and not (0 <= lev[bo] < level):
                                    continue
                                if not md.body_unpinned_rigid[bo] and md.contact_w_s[j] != 0:
                                    continue
                            r, c = self._lever(b, i, centre, quat, nrm)
                            pen = level_ - nrm @ c
                            if pen > 0:
                                found.append((pen, r, nrm))
                    if not found:
                        break
                    count = len(found)
                    dls = [(pen / (count * self._w(b, inv_i, r, nrm)), r, nrm) for pen, r, nrm in found]
                    self._apply(b, centre, quat, sum(dl * nrm for dl, _r, nrm in dls),
                                sum(np.cross(r, dl * nrm) for dl, r, nrm in dls), inv_i)
                for i in idx:
                    p[i] = centre[b] + quat_to_matrix_np(quat[b]) @ md.rest_rel_s[i]
                    qp[i] = quat_multiply_np(quat[b], md.q_rest_s[i])

    def supports(self, p, qp, pairs):
        """Levels of the stacks on the ground and their directions (supports.py)."""
        from opd_core.solver.stages.pairs import TOUCH
        from opd_core.solver.supports import HELD_COS, MAX_LEVELS

        md = self.model
        n = md.particle_count
        if not md.uses_ground:
            return None, None
        touch = TOUCH * float(md.bound_s.mean())
        gr = md.ground
        nrm = np.asarray(gr.normal)
        level = np.full(n, -1)
        normal = np.zeros((n, 3))
        for i in range(n):
            if nrm @ p[i] - gr.height - support_q(qp[i], md.radii_s[i], nrm) <= touch:
                level[i] = 0
                normal[i] = nrm

        def spread():  # a rigid body is carried as a whole
            for b in range(md.body_count):
                if not (md.body_unpinned_rigid[b] and md.uses_rigid_contacts):
                    continue
                idx = [i for i in range(md.body_ptr_s[b], md.body_ptr_s[b + 1]) if level[i] >= 0]
                if idx:
                    best = min(idx, key=lambda i: (level[i], i))
                    for i in range(md.body_ptr_s[b], md.body_ptr_s[b + 1]):
                        level[i], normal[i] = level[best], normal[best]

        spread()
        for below in range(MAX_LEVELS - 1):
            added = 0
            for i in range(n):
                if level[i] >= 0:
                    continue
                for j, nij, hs in pairs[i]:
                    if level[j] != below or (below > 0 and md.body_s[i] == md.body_s[j]):
                        continue  # within a body only the first level (supports.stack_supports)
                    if nij @ (p[i] - p[j]) - hs <= touch and nij @ normal[j] >= HELD_COS:
                        level[i], normal[i] = below + 1, normal[j]
                        added += 1
                        break
            if added == 0:
                break
            spread()
        return level, normal

    def keep_out(self, p, qp, k, d):
        """supports.keep_out on the ground: no deeper than the surface, or than it already was."""
        md = self.model
        if not md.uses_ground:
            return d
        gr = md.ground
        nrm = np.asarray(gr.normal)
        gap = nrm @ p[k] - gr.height - support_q(qp[k], md.radii_s[k], nrm)
        dn = nrm @ d
        allowed = -max(gap, 0.0)
        return d + (allowed - dn) * nrm if dn < allowed else d

    def pair_velocities(self, x, v, v_pre, pairs, shapes, shapes_end, pushed):
        """Soft particles' pair push-out gives no speed (contacts.pair_velocities): the
        contacts that ``pushed`` in the solve and are still closed."""
        from opd_core.solver.stages.pairs import VELOCITY_CONTACT_TOLERANCE

        md = self.model
        rest_speed = 2.0 * np.linalg.norm(self.s.gravity) * self.h
        snap = v.copy()

        def closed(i):
            return [(j, nrm, hs) for j, nrm, hs in pairs[i]
                    if not (md.soft_s[i] and md.unpinned_rigid_s[j]) and (i, j) in pushed
                    and nrm @ (x[i] - x[j]) - hs < VELOCITY_CONTACT_TOLERANCE * hs]

        counts = [0 if md.unpinned_rigid_s[i] else len(closed(i)) for i in range(md.particle_count)]
        for i in range(md.particle_count):
            wi = md.contact_w_s[i]
            if wi == 0 or md.unpinned_rigid_s[i] or not pairs[i]:
                continue
            total = np.zeros(3)
            for j, nrm, hs in closed(i):
                un = nrm @ (v_pre[i] - v_pre[j])
                target = un if un >= 0 else (0.0 if -un <= rest_speed
                                             else -0.5 * (md.bounce_s[i] + md.bounce_s[j]) * un)
                target += max(support(shapes_end[i], nrm) + support(shapes_end[j], nrm)
                              - support(shapes[i], nrm) - support(shapes[j], nrm), 0.0) / self.h
                vn = nrm @ (snap[i] - snap[j])
                if vn > target:
                    kj = 1 if md.unpinned_rigid_s[j] else max(counts[j], 1)
                    level, normal = self.levels_, self.normals_
                    fi = hold(level, normal, i, j, -nrm)
                    fj = hold(level, normal, j, i, nrm)
                    denominator = max(counts[i], 1) * wi * fi + kj * md.contact_w_s[j] * fj
                    if denominator == 0.0:
                        continue
                    total += (target - vn) * wi * fi / denominator * nrm
            v[i] = snap[i] + total

    def rigid_contact_velocities(self, x, v, omega, x0, v_pre, centre, quat, t0, pre_v, pre_w, lam, pairs):
        """Sequential impulses over all rigid bodies' contacts (Gauss–Seidel, body by body):
        restitution and Coulomb friction; a contact between two rigid bodies is listed once
        (by its lower particle) and gives both bodies equal and opposite impulses."""
        from opd_core.solver.stages.rigid import (MAX_RIGID_VELOCITY_SWEEPS, RIGID_VELOCITY_SWEEPS,
                                                  VELOCITY_SWEEP_TOLERANCE)

        md, h = self.model, self.h
        rest_speed = 2.0 * np.linalg.norm(self.s.gravity) * h
        active = md.body_unpinned_rigid
        listed, touched = [], set()
        for b in range(md.body_count):
            if not active[b]:
                continue
            for i in range(md.body_ptr_s[b], md.body_ptr_s[b + 1]):
                for row, nrm, _level, w_o, j, mu_s, mu_k, e in self._rows(i, pairs, x):
                    closed = lam[i, row] > 0
                    bo = -1
                    if j >= 0 and md.soft_s[j] and self._row_held.get((i, row), 1.0) == 1.0:
                        if closed:
                            touched.add(b)
                        continue  # free soft partners act through their push
                    if j >= 0 and active[md.body_s[j]]:
                        bo = md.body_s[j]
                        mirror = [c for c, (k, _n, _h) in enumerate(pairs[j]) if k == i]
                        closed = closed or bool(mirror and lam[j, 2 + mirror[0]] > 0)
                        if closed:
                            touched.add(bo)
                        if j < i:
                            continue  # j's side lists it
                    if closed:
                        touched.add(b)  # (w_o = 0: a pinned partner does not move)
                        listed.append((b, bo, i, row, nrm, 0.0, j, mu_s, mu_k, e))
        vel = {b: pre_v[b] + self._soft_push[b, :3] / h for b in touched}
        om = {b: pre_w[b] + self._soft_push[b, 3:] / h for b in touched}
        inv_i = {b: self._inv_inertia(b, quat) for b in touched}
        acc = {}

        def solve(b, bo, i, row, nrm, w_o, j, mu_s, mu_k, e, frozen=0):
            fb, fo = (0.0 if frozen == 2 else 1.0), (0.0 if frozen == 1 else 1.0)
            jn, jt = acc.get((i, row), (0.0, np.zeros(3)))
            r, c = self._lever(b, i, centre, quat, nrm)
            start = r + centre[b] - c + x0[i]
            rel_pre = pre_v[b] + np.cross(pre_w[b], start - t0[b])
            ro = None
            if bo >= 0:
                rel_pre = rel_pre - pre_v[bo] - np.cross(pre_w[bo], start - t0[bo])
                ro = r + centre[b] - centre[bo]
            elif j >= 0:
                rel_pre = rel_pre - v_pre[j]
            un = nrm @ rel_pre
            target = -e * un if -un > rest_speed else 0.0

            def rel():
                out = vel[b] + np.cross(om[b], r)
                if bo >= 0:
                    return out - vel[bo] - np.cross(om[bo], ro)
                return out - (v[j] if j >= 0 else 0.0)

            def w(u):
                out = fb * self._w(b, inv_i[b], r, u) + w_o
                return out + (fo * self._w(bo, inv_i[bo], ro, u) if bo >= 0 else 0.0)

            def push(imp):
                if fb:
                    vel[b] = vel[b] + imp / md.body_mass[b]
                    om[b] = om[b] + inv_i[b] @ np.cross(r, imp)
                if bo >= 0 and fo:
                    vel[bo] = vel[bo] - imp / md.body_mass[bo]
                    om[bo] = om[bo] - inv_i[bo] @ np.cross(ro, imp)

            wn = w(nrm)
            new = max(jn + (target - nrm @ rel()) / wn, 0.0)
            push((new - jn) * nrm)
            change = abs(new - jn) * wn  # the relative velocity's change (the sweeps' stop)
            jn = new
            if mu_k > 0 or mu_s > 0:
                vc = rel()
                tan = vc - (vc @ nrm) * nrm
                want = jt.copy()
                if np.linalg.norm(tan) > 0:
                    u = tan / np.linalg.norm(tan)
                    want = want - np.linalg.norm(tan) / w(u) * u
                if np.linalg.norm(want) > mu_s * jn:
                    want = want * (mu_k * jn / np.linalg.norm(want))
                push(want - jt)
                change = max(change, float(np.linalg.norm(want - jt)) * wn)
                jt = want
            acc[(i, row)] = (jn, jt)
            return change

        tolerance = VELOCITY_SWEEP_TOLERANCE * rest_speed
        for sweep in range(MAX_RIGID_VELOCITY_SWEEPS):
            change = 0.0
            for entry in listed:
                change = max(change, solve(*entry))
            if sweep + 1 >= RIGID_VELOCITY_SWEEPS and not change > tolerance:
                break
        # shock propagation: level by level from the ground up, the lower side held
        from opd_core.solver.stages.rigid import SHOCK_SWEEPS

        lev = self._levels if md.uses_inter_body else None
        top = int(lev.max()) if lev is not None and len(lev) else 0
        for level in range(top + 1 if top > 0 else 0):
            for sweep in range(MAX_RIGID_VELOCITY_SWEEPS):
                change = 0.0
                for entry in listed:
                    b, bo = entry[0], entry[1]
                    if lev[b] < 0:
                        continue
                    if bo < 0:
                        if lev[b] != level:
                            continue
                        frozen = 0
                    elif lev[bo] < 0:
                        continue
                    elif lev[b] == level and lev[bo] < level:
                        frozen = 1
                    elif lev[bo] == level and lev[b] < level:
                        frozen = 2
                    else:
                        continue
                    change = max(change, solve(*entry, frozen=frozen))
                if sweep + 1 >= SHOCK_SWEEPS and not change > tolerance:
                    break
        for b in touched:
            sl = slice(md.body_ptr_s[b], md.body_ptr_s[b + 1])
            v[sl] = vel[b] + np.cross(om[b], x[sl] - centre[b])
            omega[sl] = om[b]

    def body_pose(self, x, q):
        md = self.model
        centre = np.zeros((md.body_count, 3))
        quat = np.tile([1.0, 0, 0, 0], (md.body_count, 1))
        for b in range(md.body_count):
            sl = slice(md.body_ptr_s[b], md.body_ptr_s[b + 1])
            w = md.m_s[sl]
            centre[b] = (w[:, None] * x[sl]).sum(0) / w.sum()
            i0 = md.body_ptr_s[b]
            quat[b] = quat_multiply_np(q[i0], quat_conjugate_np(md.q_rest_s[i0]))
        return centre, quat

    def pairs(self, x, v, shapes, faces):
        md, h = self.model, self.h
        n = md.particle_count
        margin = 0.1 * md.bound_s.mean()
        out = [[] for _ in range(n)]
        for i in range(n):
            for j in range(n):
                if i == j or (md.inv_m_s[i] == 0 and md.inv_m_s[j] == 0):
                    continue
                if md.body_s[i] == md.body_s[j]:
                    if not (md.self_collision_s[i] and md.self_collision_s[j]):
                        continue
                    if np.linalg.norm(md.x_rest_s[j] - md.x_rest_s[i]) < 2.0 * (md.bound_s[i] + md.bound_s[j]):
                        continue
                    if j in self.members(i):
                        continue
                a, b = min(i, j), max(i, j)
                d = x[b] - x[a]
                rv = v[b] - v[a]
                same = md.body_s[a] == md.body_s[b]
                reach = md.bound_s[a] + md.bound_s[b] + margin + (0.0 if same else h * np.linalg.norm(rv))
                if np.linalg.norm(d) > reach:
                    continue
                nrm = contact_normal(shapes[a], shapes[b], d)
                if not same and md.uses_face_normals:
                    nrm = face_blend(nrm, faces[a], faces[b])
                hs = support(shapes[a], nrm) + support(shapes[b], nrm)
                gap = nrm @ d - hs
                approach = 0.0 if same else -(nrm @ rv) * h
                if gap > max(approach, 0.0) + margin:
                    continue
                out[i].append((j, nrm if i == b else -nrm, hs))
        return out

    # ---------------------------------------------------------------- substep
    def substep(self, x, v, q, omega, centre, quat):
        md, s, h = self.model, self.s, self.h
        n = md.particle_count
        g = np.asarray(s.gravity)
        p, qp = x.copy(), q.copy()
        x0, t0 = x.copy(), centre.copy()
        self.levels_ = self.normals_ = None  # supports: none until the pair passes find them
        # each particle's shape a substep ago, exp(−ωh)·q: old overlaps are measured with it
        shapes_prev = [shape_matrix(quat_multiply_np(quat_exp(-omega[i], h), q[i]), md.radii_s[i])
                       for i in range(n)]
        q0 = np.array([quat_multiply_np(q[md.body_ptr_s[b]], quat_conjugate_np(md.q_rest_s[md.body_ptr_s[b]]))
                       for b in range(md.body_count)])
        spin = {}
        for b in range(md.body_count):
            sl = slice(md.body_ptr_s[b], md.body_ptr_s[b + 1])
            if md.body_rigid[b]:
                spin[b] = (centre[b].copy(), omega[sl.start].copy())
                continue
            m = md.m_s[sl]
            c = (m[:, None] * x[sl]).sum(0) / m.sum()
            r = x[sl] - c
            ang = (m[:, None] * np.cross(r, v[sl])).sum(0)
            second = np.zeros((3, 3))
            for t, i in enumerate(range(sl.start, sl.stop)):
                sm = shape_matrix(q[i], md.radii_s[i])
                ang += 0.2 * m[t] * (np.trace(sm) * np.eye(3) - sm) @ omega[i]
                second += m[t] * np.outer(r[t], r[t]) + 0.2 * m[t] * sm
            spin[b] = (c, np.linalg.solve(np.trace(second) * np.eye(3) - second, ang))
        for i in range(n):
            if md.inv_m_s[i] == 0.0:
                continue
            v[i] = v[i] + h * g
            p[i] = x[i] + h * v[i]
            w = np.linalg.norm(omega[i])
            if w * h > s.max_rotation:
                omega[i] = omega[i] * (s.max_rotation / (w * h))
            b = md.body_s[i]
            if not md.body_pinned[b]:  # centripetal term of the exact rotation of the body
                sc, sw = spin[b]
                wl = min(np.linalg.norm(sw), s.max_rotation / h)
                if wl > 0:
                    nrm = sw / np.linalg.norm(sw)
                    r = x[i] - sc
                    p[i] += 2.0 * (np.cos(wl * h) - 1.0) * (r - (nrm @ r) * nrm)
            qp[i] = quat_multiply_np(quat_exp(omega[i], h), q[i])
            qp[i] /= np.linalg.norm(qp[i])
        shapes = [shape_matrix(q[i], md.radii_s[i]) for i in range(n)]
        self._shapes = shapes
        faces = [quat_to_matrix_np(q[i]) @ md.face_normal_s[i] for i in range(n)]
        pairs = self.pairs(x, v, shapes, faces) if md.uses_pairs else None
        contacts = None
        if md.uses_rigid_contacts:
            first = md.body_ptr_s[:-1]
            pre_w = omega[first].copy()
            pre_v = np.array([(md.m_s[md.body_ptr_s[b]:md.body_ptr_s[b + 1], None]
                               * v[md.body_ptr_s[b]:md.body_ptr_s[b + 1]]).sum(0) / md.body_mass[b]
                              for b in range(md.body_count)])
            lam_c = np.zeros((n, 2 + self.s.contact_capacity))
            self._soft_push = np.zeros((md.body_count, 6))
            self._row_held = {}  # (i, row) → how freely a soft partner moved (rows.held)
            contacts = (x, v, centre, quat, t0, q0, pre_v, pre_w, lam_c, pairs)
        lam = np.zeros((n, 3))
        pushed = set()  # pair contacts (i, j) that pushed in the solve (the velocity pass's)
        for b in range(md.body_count):
            i0 = md.body_ptr_s[b]
            quat[b] = quat_multiply_np(qp[i0], quat_conjugate_np(md.q_rest_s[i0]))
        for _ in range(s.iterations):
            if md.uses_soft:
                cs, rs, qs = {}, {}, {}
                for k in range(n):
                    if not md.soft_s[k]:
                        continue
                    mem = self.members(k)
                    w = md.cluster_w_s[mem]
                    c = (w[:, None] * p[mem]).sum(0) / w.sum()
                    cbar = md.cluster_rest_centre_s[k]
                    a = sum(w[t] * np.outer(p[j] - c, md.x_rest_s[j] - cbar) for t, j in enumerate(mem))
                    a = a + sum(ellipsoid_moment(qp[j], md.q_rest_s[j], md.radii_s[j], md.cluster_w_s[j])
                                for j in mem)
                    q0 = quat_multiply_np(qp[k], quat_conjugate_np(md.q_rest_s[k]))
                    qs[k] = extract_rotation(a, q0, s.rotation_iterations)
                    cs[k], rs[k] = c, quat_to_matrix_np(qs[k])
                # the whole-body cluster of each soft body, from the same p
                self.body_fit(p, np.zeros((n, 3)), centre, quat, False, qp)
                for i in range(n):
                    if not md.soft_s[i]:
                        continue
                    goals = [cs[k] + rs[k] @ (md.x_rest_s[i] - md.cluster_rest_centre_s[k])
                             for k in self.members(i)]
                    b = md.body_s[i]
                    body_goal = centre[b] + quat_to_matrix_np(quat[b]) @ md.rest_rel_s[i]
                    from opd_core.solver.stages.soft import BODY_GOAL_WEIGHT as wb

                    cons = p[i] - ((1.0 - wb) * np.mean(goals, axis=0) + wb * body_goal)
                    qp[i] = quat_multiply_np(qs[i], md.q_rest_s[i])
                    if md.inv_m_s[i] == 0.0:
                        continue
                    dl = (-cons - self.beta[i] * lam[i]) / (1.0 + self.beta[i])
                    lam[i] += dl
                    p[i] += dl
            dp = np.zeros((n, 3))
            pushed_g = np.zeros(n) if _ == 0 else pushed_g  # the largest push over the iterations
            if md.uses_ground:
                gr = md.ground
                nrm = np.asarray(gr.normal)
                for i in range(n):
                    if md.inv_m_s[i] == 0.0 or md.unpinned_rigid_s[i]:
                        continue
                    d = nrm @ p[i] - gr.height - support_q(qp[i], md.radii_s[i], nrm)
                    if d >= 0:
                        continue
                    pen = -d
                    push = pen
                    old = gr.height + support(shapes[i], nrm) - nrm @ x[i]
                    if md.soft_s[i] and old > 0:  # an old penetration: only a part per substep
                        push = max(pen - (1.0 - self.self_relax) * old, 0.0)
                    pushed_g[i] = max(pushed_g[i], push)
                    corr = push * nrm
                    if md.uses_friction:
                        disp = p[i] + corr - x[i]
                        tan = disp - (disp @ nrm) * nrm
                        t = np.linalg.norm(tan)
                        if t > 0:
                            ms = 0.5 * (md.mu_s_s[i] + gr.static_friction)
                            mk = 0.5 * (md.mu_k_s[i] + gr.dynamic_friction)
                            corr = corr - tan * (1.0 if t < ms * push else min(mk * push / t, 1.0))
                    if md.soft_s[i]:
                        p[i] += corr
                    else:
                        dp[i] += corr
            if md.uses_pairs:
                from opd_core.solver.stages.pairs import CONTACT_PASSES

                self.levels_, self.normals_ = self.supports(p, qp, pairs)
                level, normal = self.levels_, self.normals_
                for pass_ in range(CONTACT_PASSES):  # Jacobi passes, applied in between
                    add = np.zeros((n, 3))

                    def handled(i, j):  # a soft particle's contacts with an unpinned rigid body
                        return md.soft_s[i] and md.unpinned_rigid_s[j]

                    counts = [0 if md.unpinned_rigid_s[i] else
                              sum(1 for j, nrm, hs in pairs[i] if not handled(i, j) and nrm @ (p[i] - p[j]) - hs < 0)
                              for i in range(n)]
                    for i in range(n):
                        wi = md.contact_w_s[i]
                        if wi == 0.0 or md.unpinned_rigid_s[i]:
                            continue
                        for j, nrm, hs in pairs[i]:
                            if handled(i, j):
                                continue  # the rigid body's pass pushes both
                            cval = nrm @ (p[i] - p[j]) - hs
                            if cval >= 0:
                                continue
                            pen = -cval
                            kj = 1 if md.unpinned_rigid_s[j] else max(counts[j], 1)
                            fi = hold(level, normal, i, j, nrm)
                            fj = hold(level, normal, j, i, -nrm)
                            denominator = max(counts[i], 1) * wi * fi + kj * md.contact_w_s[j] * fj
                            if denominator == 0.0:
                                continue
                            weight = wi * fi / denominator
                            # overlap at the substep's start, with the shapes of a substep ago
                            old = support(shapes_prev[i], nrm) + support(shapes_prev[j], nrm) - nrm @ (x[i] - x[j])
                            push = max(pen - (1.0 - self.self_relax) * old, 0.0) if old > 0 else pen
                            normal = push  # friction's limit (before the bounce)
                            u = (p[i] - x[i]) - (p[j] - x[j])
                            un = u @ nrm
                            if -un > self.rest_threshold:
                                push += max(0.5 * (md.bounce_s[i] + md.bounce_s[j]) * (-2 * un - pen), 0.0)
                            if push > 0:
                                pushed.add((i, j))
                            corr = push * nrm
                            if md.uses_friction and md.body_s[i] != md.body_s[j]:
                                tan = u - un * nrm
                                t = np.linalg.norm(tan)
                                if t > 0:
                                    ms = 0.5 * (md.mu_s_s[i] + md.mu_s_s[j])
                                    mk = 0.5 * (md.mu_k_s[i] + md.mu_k_s[j])
                                    corr = corr - tan * (1.0 if t < ms * normal else min(mk * normal / t, 1.0))
                            add[i] += weight * corr
                    for i in range(n):
                        if md.soft_s[i]:
                            p[i] += self.keep_out(p, qp, i, add[i])
                        elif pass_ == 0:  # a pinned body's particles do not move until its fit
                            dp[i] += add[i]
            if md.uses_rigid:
                self.rigid_fit(p, qp, dp, centre, quat, contacts)
        new_v = (p - x) / h
        new_omega = np.zeros((n, 3))
        for i in range(n):
            dq = quat_multiply_np(qp[i], quat_conjugate_np(q[i]))
            if dq[0] < 0:
                dq = -dq
            sv = np.linalg.norm(dq[1:])
            new_omega[i] = 2 * dq[1:] / h if sv < 1e-12 else dq[1:] / sv * 2 * np.arctan2(sv, dq[0]) / h
        v_pre = v.copy()
        x[:], v[:], omega[:] = p, new_v, new_omega
        q[:] = qp / np.linalg.norm(qp, axis=1, keepdims=True)
        shapes_end = [shape_matrix(q[i], md.radii_s[i]) for i in range(n)]
        if md.uses_ground:
            self.restitution(x, v, v_pre, omega, pushed_g, shapes, shapes_end)
        if md.uses_pairs:
            self.pair_velocities(x, v, v_pre, pairs, shapes, shapes_end, pushed)
        if contacts is not None:
            self.rigid_contact_velocities(x, v, omega, x0, v_pre, centre, quat, t0, pre_v, pre_w,
                                          lam_c, pairs)
        if np.any(self.damp > 0):
            for b in range(md.body_count):
                k = self.damp[b]
                if k == 0:
                    continue
                sl = slice(md.body_ptr_s[b], md.body_ptr_s[b + 1])
                m = md.m_s[sl]
                xm = x[sl] - 0.5 * h * v[sl]  # the substep's midpoints
                c = (m[:, None] * xm).sum(0) / m.sum()
                vc = (m[:, None] * v[sl]).sum(0) / m.sum()
                r = xm - c
                ang = (m[:, None] * np.cross(r, v[sl])).sum(0)
                for t, i in enumerate(range(sl.start, sl.stop)):  # the particles' own spin
                    sm = shape_matrix(self._damp_q[i], md.radii_s[i])
                    ang += 0.2 * m[t] * (np.trace(sm) * np.eye(3) - sm) @ omega[i]
                second = sum(m[t] * np.outer(r[t], r[t]) + 0.2 * m[t] * shape_matrix(q_i, md.radii_s[sl][t])
                             for t, q_i in enumerate(self._damp_q[sl]))
                inertia = np.trace(second) * np.eye(3) - second
                om = np.linalg.solve(inertia, ang)
                for t, i in enumerate(range(sl.start, sl.stop)):
                    if md.inv_m_s[i] == 0:
                        continue
                    v[i] += k * (vc + np.cross(om, r[t]) - v[i])
                    omega[i] += k * (om - omega[i])

    def restitution(self, x, v, v_pre, omega, pushed, shapes, shapes_end):
        """Velocity-level ground restitution of the particles the ground ``pushed``; rigid bodies
        refit their velocity to it."""
        from opd_core.solver.stages.planes import VELOCITY_FIT_WEIGHT

        md = self.model
        nrm = np.asarray(md.ground.normal)
        rest_speed = 2.0 * np.linalg.norm(self.s.gravity) * self.h
        flag = np.zeros(md.particle_count, dtype=bool)
        for i in range(md.particle_count):
            if pushed[i] == 0.0:
                continue
            vpre = nrm @ v_pre[i]
            if not vpre < 0.0:
                continue
            e = 0.0 if -vpre <= rest_speed else 0.5 * (md.bounce_s[i] + md.ground.bounce)
            rise = max(support(shapes_end[i], nrm) - support(shapes[i], nrm), 0.0) / self.h
            dv = -e * vpre + rise - nrm @ v[i]
            v[i] += dv * nrm
            if dv > 0 and md.uses_friction:  # the impulse's Coulomb friction
                ms = 0.5 * (md.mu_s_s[i] + md.ground.static_friction)
                mk = 0.5 * (md.mu_k_s[i] + md.ground.dynamic_friction)
                tan = v[i] - (nrm @ v[i]) * nrm
                t = np.linalg.norm(tan)
                if t > 0 and (ms > 0 or mk > 0):
                    v[i] -= tan * (1.0 if t < ms * dv else min(mk * dv / t, 1.0))
            flag[i] = True
        for b in range(md.body_count):
            sl = slice(md.body_ptr_s[b], md.body_ptr_s[b + 1])
            if not md.body_rigid[b] or not flag[sl].any():
                continue
            w = np.where(flag[sl], VELOCITY_FIT_WEIGHT * md.body_mass[b], md.m_s[sl])
            c = (w[:, None] * x[sl]).sum(0) / w.sum()
            vc = (w[:, None] * v[sl]).sum(0) / w.sum()
            r = x[sl] - c
            ang = (w[:, None] * np.cross(r, v[sl])).sum(0)
            second = np.zeros((3, 3))
            for t, i in enumerate(range(sl.start, sl.stop)):
                sm = shape_matrix(self._damp_q[i], md.radii_s[i])
                ang += 0.2 * w[t] * (np.trace(sm) * np.eye(3) - sm) @ omega[i]
                second += w[t] * np.outer(r[t], r[t]) + 0.2 * w[t] * sm
            om = np.linalg.solve(np.trace(second) * np.eye(3) - second, ang)
            v[sl] = vc + np.cross(om, r)
            omega[sl] = om

    def step(self, x, v, q, omega):
        """One frame on solver-order copies (modified in place)."""
        centre, quat = self.body_pose(x, q)
        for _ in range(self.s.substeps):
            self._damp_q = q.copy()
            self.substep(x, v, q, omega, centre, quat)
