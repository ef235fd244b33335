"""A competent NumPy/SciPy implementation of hbmjax's algorithm, for side-by-side timing.

Same unknowns, AFT (θ and θ̇ from one complex inverse FFT, f by rfft), residual scaling,
Galerkin-matrix Jacobian (assembled from one complex FFT of ∂f/∂θ + i ∂f/∂θ̇), Newton tolerance
(the last iterate checked by its residual alone where quadratic convergence predicts it), pseudo-arclength predictor/corrector and
step control as `hbmjax._continuation`. The clutch derivatives are written by hand (chain rule),
which is exactly what autodiff saves. Single DOF (the paper's clutch system).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


class NumpyClutchHBM:
    def __init__(self, K, N_t, eta=1, *, k=(10.1, 61.8, 595.8, 1838.0), H=(0.98, 1.96, 19.6, 26.5), pp=(0.05, 0.16, 0.30, 0.39),
                 pn=(0.04, 0.05, 0.09, 0.15), sC=1e3, sH=0.1, I=0.138, c=1.59, Tp=251.5, phi=-1.93):
        self.K, self.N, self.eta = K, N_t, eta
        self.k, self.H = np.asarray(k), np.asarray(H)
        self.pp, self.pn = np.asarray(pp)[:-1, None], np.asarray(pn)[:-1, None]
        self.dk = (self.k[1:] - self.k[:-1])[:, None]
        self.dH = ((self.H[1:] - self.H[:-1]) / 4)[:, None]
        self.sC, self.sH, self.I, self.c = sC, sH, I, c
        self.wref = np.sqrt(1838.0 / I)
        self.scale = I * self.wref**2
        self.F = np.zeros(2 * K + 1)
        self.F[2 * eta - 1], self.F[2 * eta] = Tp * np.cos(phi), -Tp * np.sin(phi)
        self.kk = np.arange(1, K + 1)
        m = np.arange(-K, K + 1)
        self.idx = np.mod(m[:, None] - m[None, :], N_t)
        Q = np.zeros((2 * K + 1, 2 * K + 1), complex)
        Qp = np.zeros((2 * K + 1, 2 * K + 1), complex)
        Q[K, 0] = Qp[0, K] = 1.0
        for j in range(1, K + 1):
            Q[K + j, 2 * j - 1], Q[K + j, 2 * j] = 0.5, -0.5j
            Q[K - j, 2 * j - 1], Q[K - j, 2 * j] = 0.5, 0.5j
            Qp[2 * j - 1, K + j], Qp[2 * j, K + j] = 2.0, 2.0j
        self.Q, self.Qp = Q, Qp
        D = np.zeros((2 * K + 1, 2 * K + 1))
        for j in range(1, K + 1):
            D[2 * j - 1, 2 * j], D[2 * j, 2 * j - 1] = j, -j
        self.D = D

    # AFT
    def to_time(self, c):
        spec = np.zeros(self.N // 2 + 1, complex)
        spec[0] = self.N * c[0]
        spec[1 : self.K + 1] = 0.5 * self.N * (c[1::2] - 1j * c[2::2])
        return np.fft.irfft(spec, n=self.N)

    def from_time(self, x):
        X = np.fft.rfft(x)
        out = np.empty(2 * self.K + 1)
        out[0] = X[0].real / self.N
        out[1::2] = 2 * X[1 : self.K + 1].real / self.N
        out[2::2] = -2 * X[1 : self.K + 1].imag / self.N
        return out

    def deriv(self, c, wb):
        out = np.zeros_like(c)
        out[1::2] = self.kk * wb * c[2::2]
        out[2::2] = -self.kk * wb * c[1::2]
        return out

    # clutch torque and its hand-written derivatives (Eqs. 1-6, no preload)
    def torque(self, th, thd):
        s = np.tanh(self.sH * thd)
        xp, xn = th - self.pp, th + self.pn
        tp, tn = np.tanh(self.sC * xp), np.tanh(self.sC * xn)
        T = self.k[0] * th + 0.5 * np.sum(self.dk * (xp * (tp + 1) - xn * (tn - 1)), axis=0)
        T += self.H[-1] / 2 * s + np.sum(self.dH * (tp * (1 + s) + tn * (1 - s)), axis=0)
        sp, sn, ss = 1 - tp**2, 1 - tn**2, self.sH * (1 - s**2)
        dth = self.k[0] + 0.5 * np.sum(self.dk * ((tp + 1) + self.sC * xp * sp - (tn - 1) - self.sC * xn * sn), axis=0)
        dth += np.sum(self.dH * self.sC * (sp * (1 + s) + sn * (1 - s)), axis=0)
        dthd = self.H[-1] / 2 * ss + np.sum(self.dH * (tp - tn), axis=0) * ss
        return T, dth, dthd

    def galerkin(self, S):
        Sh = np.fft.fft(S) / self.N
        return (self.Qp @ Sh[self.idx] @ self.Q).real

    def to_time_pair(self, c, d):
        """(to_time(c), to_time(d)) from one complex inverse FFT of c + i w d (w: a power of two
        that makes both parts as large), as hbmjax's `_harmonics.to_time_pair`."""
        w = 2.0 ** np.round(np.log2(max(np.max(np.abs(c)), 1e-300) / max(np.max(np.abs(d)), 1e-300)))
        spec = np.zeros(self.N, complex)
        z0, zk = c[0] + 1j * w * d[0], (c[1::2] - 1j * c[2::2]) + 1j * w * (d[1::2] - 1j * d[2::2])
        zc = (c[1::2] + 1j * c[2::2]) + 1j * w * (d[1::2] + 1j * d[2::2])
        spec[0], spec[1 : self.K + 1], spec[self.N - self.K :] = self.N * z0, 0.5 * self.N * zk, 0.5 * self.N * zc[::-1]
        z = np.fft.ifft(spec)
        return z.real, z.imag / w

    def galerkin_pair(self, S, D):
        """(galerkin(S), galerkin(D)) from one complex FFT of S + i w D (`_harmonics.galerkin_pair`)."""
        w = 2.0 ** np.round(np.log2(max(np.max(np.abs(S)), 1e-300) / max(np.max(np.abs(D)), 1e-300)))
        Z = np.fft.fft(S + 1j * w * D) / self.N
        Zm = np.conj(Z[(-np.arange(self.N)) % self.N])
        Sh, Dh = 0.5 * (Z + Zm), (-0.5j / w) * (Z - Zm)
        return (self.Qp @ Sh[self.idx] @ self.Q).real, (self.Qp @ Dh[self.idx] @ self.Q).real

    def residual(self, y):
        c, wbar = y[:-1], y[-1]
        wb = wbar * self.wref / self.eta
        v = self.deriv(c, wb)
        a = self.deriv(v, wb)
        T = self.torque(*self.to_time_pair(c, v))[0]
        return (self.I * a + self.c * v + self.from_time(T) - self.F) / self.scale

    def residual_jacobian(self, y):
        c, wbar = y[:-1], y[-1]
        wb = wbar * self.wref / self.eta
        v = self.deriv(c, wb)
        a = self.deriv(v, wb)
        T, dth, dthd = self.torque(*self.to_time_pair(c, v))
        eps = (self.I * a + self.c * v + self.from_time(T) - self.F) / self.scale
        P1 = self.D * wb
        Sh, Dh = self.galerkin_pair(dth, dthd)
        J = (self.I * P1 @ P1 + self.c * P1 + Sh + Dh @ P1) / self.scale
        e_w = (2 * self.I * a + self.c * v + Dh @ v) / (wbar * self.scale)
        return eps, J, e_w

    def newton(self, fj, y, tol, max_iter, max_step=np.inf, contraction=np.inf, turn_row=None, cos_turn=-np.inf, res=None):
        """As `hbmjax._corrector.newton`: (y, ‖F‖∞, iterations, converged, J, turned, τ). An update
        that does not contract by `contraction` stops it; with turn_row, so does a tangent at the
        iterate (J τ = e_last, same factorisation) that turned from turn_row past cos_turn. With
        res (F alone), an iterate whose residual r_k³/r_{k−1}² predicts converged is checked by
        res alone (J and τ then from the iterate before)."""
        it, d_last, d_before, r_last, tau, J = 0, np.inf, np.inf, np.inf, None, None
        check = False
        while True:
            if check:
                F = res(y)
                r = np.max(np.abs(F))
                if r <= tol:
                    return y, r, it, True, J, False, tau
            F, J = fj(y)
            r = np.max(np.abs(F))
            if r <= tol or not np.isfinite(r):  # τ of the linearisation before, as hbmjax
                return y, r, it, bool(r <= tol), J, False, tau if res is not None else None
            if it >= 2 and d_last > contraction * d_before:  # the order of hbmjax's result codes
                return y, r, it, False, J, False, None
            lu = scipy.linalg.lu_factor(J, check_finite=False)
            tau = None
            if turn_row is not None:
                tau = scipy.linalg.lu_solve(lu, np.eye(len(F))[-1], check_finite=False)
                if it >= 1 and turn_row @ tau < cos_turn * np.linalg.norm(tau):
                    return y, r, it, False, J, True, tau
            if it >= max_iter:
                return y, r, it, False, J, False, tau
            dy = scipy.linalg.lu_solve(lu, F, check_finite=False)
            d = np.max(np.abs(dy))
            y = y - min(1.0, max_step / max(d, 1e-300)) * dy
            check = res is not None and it >= 1 and r**3 <= 0.01 * tol * r_last**2
            d_before, d_last, r_last = d_last, d, r
            it += 1

    def continuation(self, start, stop, *, ds=0.02, ds_min=1e-5, ds_max=0.1, tol=1e-10, max_iter=12, max_turn=0.5, max_points=2000,
                     resolution=1e-3, contraction=0.5):
        """The step control of `hbmjax._step.step` with detection off: second-order predictor,
        early stops (contraction, turned tangent), the secant test, shrink by cause."""
        N = 2 * self.K + 1
        cos_turn, cos_sec = np.cos(max_turn), np.cos(np.radians(15.0))

        def fj0(x):
            e, J, _ = self.residual_jacobian(np.append(x, start))
            return e, J

        x0, r0, _, ok, _, _, _ = self.newton(fj0, np.zeros(N), tol, 4 * max_iter, 0.2)
        if not ok:
            raise RuntimeError("initial point did not converge")
        y = np.append(x0, start)
        e, J, ew = self.residual_jacobian(y)
        e_lam = np.zeros(N + 1)
        e_lam[-1] = 1
        t = np.linalg.solve(np.vstack([np.column_stack([J, ew]), e_lam]), e_lam)
        t /= np.linalg.norm(t)
        Y = [y]
        steps = 0
        t_prev, h_prev = None, None
        while steps < 4 * max_points and len(Y) < max_points:
            steps += 1
            yp = y + ds * t
            if t_prev is not None:
                bend = 0.5 * ds * ds * (t - t_prev) / h_prev
                yp = yp + bend * min(1.0, 0.5 * ds / max(np.linalg.norm(bend), 1e-300))

            def fj(z):
                e, J, ew = self.residual_jacobian(z)
                return np.append(e, t @ (z - yp)), np.vstack([np.column_stack([J, ew]), t])

            at_min = ds <= ds_min * 1.000001
            z, r, its, ok, A, turned, tau = self.newton(fj, yp, tol, max_iter, contraction=contraction, turn_row=t,
                                                        cos_turn=-np.inf if at_min else cos_turn,
                                                        res=lambda z: np.append(self.residual(z), t @ (z - yp)))
            tn = tau if tau is not None else np.linalg.solve(A, e_lam)  # from the last factorisation, as hbmjax
            tn = tn / np.linalg.norm(tn)
            turned = turned or (ok and tn @ t < cos_turn)
            h = np.linalg.norm(z - y)
            d = (z - y) / max(h, 1e-300)
            straight = ds <= resolution * 1.000001 or min(d @ t, d @ tn) >= cos_sec
            if ok and (at_min or not turned) and straight:
                t_prev, h_prev = t, h
                y, t = z, tn
                Y.append(y)
                ds = float(np.clip(ds * np.clip(np.sqrt(4.0 / max(its, 1)), 0.5, 2.0), ds_min, ds_max))
                if y[-1] >= stop:
                    break
            else:
                if ok and (at_min or not turned):  # only the secant test failed
                    ds = max(ds * 0.5, min(resolution, ds))
                elif turned and not at_min:
                    ang = np.arccos(np.clip(tn @ t, -1.0, 1.0))
                    ds *= 2.0 ** -float(np.clip(np.ceil(np.log2(ang / (0.8 * max_turn))), 1.0, 3.0))
                else:
                    ds *= 0.5
                if ds < ds_min * 0.999999:
                    break
                ds = max(ds, ds_min * 0.5)
        return np.array(Y)
