/* fieldplan: the reduced Riccati recursion of riccati_lq.py, in C.
 *
 * Row-major arrays; sizes are arguments, so one library serves every problem shape.
 * K stages, nx states, nf force components, na commands, nfx held terminal components.
 * The step's Jacobian A_k is block diagonal (blocks of bs states); the command-state
 * curvature S_k (na x nx) is nonzero only in the ns columns scol; Gam (nx x nf) has at
 * most two nonzeros a column.  Notation and formulas: riccati_lq.py.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define IDX(i, j, ld) ((size_t)(i) * (size_t)(ld) + (size_t)(j))

/* C = alpha A B + beta C, A (m x k), B (k x n), all row-major with their widths */
static void mm(int m, int n, int k, double alpha, const double *restrict A, int lda,
               const double *restrict B, int ldb, double beta, double *restrict C, int ldc) {
  for (int i = 0; i < m; i++) {
    double *ci = C + IDX(i, 0, ldc);
    if (beta == 0.0) memset(ci, 0, sizeof(double) * (size_t)n);
    else if (beta != 1.0) for (int j = 0; j < n; j++) ci[j] *= beta;
    for (int l = 0; l < k; l++) {
      double a = alpha * A[IDX(i, l, lda)];
      if (a == 0.0) continue;
      const double *bl = B + IDX(l, 0, ldb);
      for (int j = 0; j < n; j++) ci[j] += a * bl[j];
    }
  }
}

/* C = alpha A^T B + beta C, A (k x m), B (k x n) */
static void mtm(int m, int n, int k, double alpha, const double *restrict A, int lda,
                const double *restrict B, int ldb, double beta, double *restrict C, int ldc) {
  for (int i = 0; i < m; i++) {
    double *ci = C + IDX(i, 0, ldc);
    if (beta == 0.0) memset(ci, 0, sizeof(double) * (size_t)n);
    else if (beta != 1.0) for (int j = 0; j < n; j++) ci[j] *= beta;
  }
  for (int l = 0; l < k; l++) {
    const double *al = A + IDX(l, 0, lda), *bl = B + IDX(l, 0, ldb);
    for (int i = 0; i < m; i++) {
      double a = alpha * al[i];
      if (a == 0.0) continue;
      double *ci = C + IDX(i, 0, ldc);
      for (int j = 0; j < n; j++) ci[j] += a * bl[j];
    }
  }
}

/* lower Cholesky factor of a symmetric n x n matrix in place (upper part zeroed); 0: ok */
static int chol(int n, double *a) {
  for (int j = 0; j < n; j++) {
    double d = a[IDX(j, j, n)];
    for (int l = 0; l < j; l++) d -= a[IDX(j, l, n)] * a[IDX(j, l, n)];
    if (!(d > 0.0)) return 1;
    d = sqrt(d);
    a[IDX(j, j, n)] = d;
    for (int i = j + 1; i < n; i++) {
      double s = a[IDX(i, j, n)];
      for (int l = 0; l < j; l++) s -= a[IDX(i, l, n)] * a[IDX(j, l, n)];
      a[IDX(i, j, n)] = s / d;
    }
    for (int i = 0; i < j; i++) a[IDX(i, j, n)] = 0.0;
  }
  return 0;
}

/* inverse of a lower triangular n x n matrix (out lower, upper zero) */
static void tri_inv(int n, const double *l, double *out) {
  memset(out, 0, sizeof(double) * (size_t)n * (size_t)n);
  for (int j = 0; j < n; j++) {
    out[IDX(j, j, n)] = 1.0 / l[IDX(j, j, n)];
    for (int i = j + 1; i < n; i++) {
      double s = 0.0;
      for (int m = j; m < i; m++) s -= l[IDX(i, m, n)] * out[IDX(m, j, n)];
      out[IDX(i, j, n)] = s / l[IDX(i, i, n)];
    }
  }
}

/* eigen-decomposition of a symmetric n x n matrix by cyclic Jacobi: a is destroyed, ev
   gets the eigenvalues, v (n x n) the eigenvectors as columns */
static void jacobi(int n, double *a, double *ev, double *v) {
  for (int i = 0; i < n; i++)
    for (int j = 0; j < n; j++) v[IDX(i, j, n)] = i == j;
  for (int sweep = 0; sweep < 60; sweep++) {
    double off = 0.0, tot = 0.0;
    for (int i = 0; i < n; i++)
      for (int j = 0; j < n; j++) {
        double x = a[IDX(i, j, n)] * a[IDX(i, j, n)];
        tot += x;
        if (i != j) off += x;
      }
    if (off <= 1e-30 * tot || off == 0.0) break;
    for (int p = 0; p < n - 1; p++)
      for (int q = p + 1; q < n; q++) {
        double apq = a[IDX(p, q, n)];
        if (apq == 0.0) continue;
        double theta = (a[IDX(q, q, n)] - a[IDX(p, p, n)]) / (2.0 * apq);
        double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
        double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < n; k++) {
          double akp = a[IDX(k, p, n)], akq = a[IDX(k, q, n)];
          a[IDX(k, p, n)] = c * akp - s * akq;
          a[IDX(k, q, n)] = s * akp + c * akq;
        }
        for (int k = 0; k < n; k++) {
          double apk = a[IDX(p, k, n)], aqk = a[IDX(q, k, n)];
          a[IDX(p, k, n)] = c * apk - s * aqk;
          a[IDX(q, k, n)] = s * apk + c * aqk;
        }
        for (int k = 0; k < n; k++) {
          double vkp = v[IDX(k, p, n)], vkq = v[IDX(k, q, n)];
          v[IDX(k, p, n)] = c * vkp - s * vkq;
          v[IDX(k, q, n)] = s * vkp + c * vkq;
        }
      }
  }
  for (int i = 0; i < n; i++) ev[i] = a[IDX(i, i, n)];
}

/* inverse of a symmetric n x n matrix (a is destroyed) and its number of negative
   eigenvalues; tmp: 2 n^2 + n doubles.  Returns -1 when it is (numerically) singular. */
static int sym_inverse(int n, double *a, double *inv, double *tmp) {
  double *c = tmp, *ci = tmp + (size_t)n * n;
  memcpy(c, a, sizeof(double) * (size_t)n * n);
  if (chol(n, c) == 0) {
    double dmin = INFINITY, dmax = 0.0;
    for (int i = 0; i < n; i++) {
      double d = c[IDX(i, i, n)] * c[IDX(i, i, n)];
      dmin = d < dmin ? d : dmin;
      dmax = d > dmax ? d : dmax;
    }
    if (dmin < 1e-12 * (dmax > 1.0 ? dmax : 1.0)) return -1;
    tri_inv(n, c, ci);
    mtm(n, n, n, 1.0, ci, n, ci, n, 0.0, inv, n);  /* L^-T L^-1 */
    return 0;
  }
  double *ev = tmp + 2 * (size_t)n * n, *v = c;
  jacobi(n, a, ev, v);
  double emax = 0.0;
  for (int i = 0; i < n; i++) emax = fabs(ev[i]) > emax ? fabs(ev[i]) : emax;
  int neg = 0;
  for (int i = 0; i < n; i++) {
    if (fabs(ev[i]) < 1e-12 * (emax > 1.0 ? emax : 1.0)) return -1;
    neg += ev[i] < 0.0;
  }
  for (int i = 0; i < n; i++)
    for (int j = 0; j < n; j++) {
      double s = 0.0;
      for (int k = 0; k < n; k++) s += v[IDX(i, k, n)] * v[IDX(j, k, n)] / ev[k];
      inv[IDX(i, j, n)] = s;
    }
  return neg;
}

static void symmetrize(int n, double *a) {
  for (int i = 0; i < n; i++)
    for (int j = i + 1; j < n; j++) {
      double m = 0.5 * (a[IDX(i, j, n)] + a[IDX(j, i, n)]);
      a[IDX(i, j, n)] = m;
      a[IDX(j, i, n)] = m;
    }
}

/* out (nx x m) = A_k^T X (X nx x m), A block diagonal with blocks of bs */
static void at_x(int nx, int bs, int m, const double *A, const double *X, int ldx,
                 double *out, int ldo) {
  for (int b0 = 0; b0 < nx; b0 += bs)
    for (int i = b0; i < b0 + bs; i++) {
      double *oi = out + IDX(i, 0, ldo);
      memset(oi, 0, sizeof(double) * (size_t)m);
      for (int l = b0; l < b0 + bs; l++) {
        double a = A[IDX(l, i, nx)];
        if (a == 0.0) continue;
        const double *xl = X + IDX(l, 0, ldx);
        for (int j = 0; j < m; j++) oi[j] += a * xl[j];
      }
    }
}

/* out (m x nx) = X A_k (X m x nx) */
static void x_a(int nx, int bs, int m, const double *X, int ldx, const double *A,
                double *out, int ldo) {
  for (int i = 0; i < m; i++) {
    const double *xi = X + IDX(i, 0, ldx);
    double *oi = out + IDX(i, 0, ldo);
    for (int b0 = 0; b0 < nx; b0 += bs)
      for (int j = b0; j < b0 + bs; j++) {
        double s = 0.0;
        for (int l = b0; l < b0 + bs; l++) s += xi[l] * A[IDX(l, j, nx)];
        oi[j] = s;
      }
  }
}

/* Return codes: 0 solved; 1 wrong inertia; 2 singular; 3 G R^-1 G^T not positive
   definite; 4 out of memory.  n_neg_out: negative eigenvalues of the stages and of Psi. */
int fp_riccati(int K, int nx, int nf, int na, int nfx, int bs, int ns, const int *scol,
               const double *Q, const double *q, const double *S, const double *R,
               const double *r, const double *A, const double *G, const double *c,
               const double *gam, const int *fidx, const double *e, double *dx, double *dv,
               double *lam, double *nu, int *n_neg_out) {
  /* Gam's nonzeros, column by column (at most two) */
  int grow[2 * 256];
  double gval[2 * 256];
  int gcnt[256];
  if (nf > 256) return 4;
  for (int f = 0; f < nf; f++) {
    gcnt[f] = 0;
    for (int i = 0; i < nx; i++)
      if (gam[IDX(i, f, nf)] != 0.0) {
        if (gcnt[f] == 2) return 4;
        grow[2 * f + gcnt[f]] = i;
        gval[2 * f + gcnt[f]] = gam[IDX(i, f, nf)];
        gcnt[f]++;
      }
  }
  size_t nxx = (size_t)nx * nx, nfn = (size_t)nf * nx, nff = (size_t)nf * nf;
  size_t per = nxx + nx + (size_t)nx * nfx + nfn + nf + nff + na;  /* stored per stage */
  size_t tmp_n = 8 * nxx + 8 * nfn + 12 * nff + 4 * (size_t)nf * na + 4 * (size_t)nx * nfx
                 + 8 * (size_t)nfx * nfx + 4 * (size_t)ns * ns + 16 * (size_t)(nx + na + nf)
                 + 64;
  double *mem = malloc(sizeof(double) * (per * (size_t)(K + 1) + tmp_n));
  if (!mem) return 4;
  double *Ps = mem, *ps = Ps + nxx * (K + 1), *Pis = ps + (size_t)nx * (K + 1);
  double *Es = Pis + (size_t)nx * nfx * (K + 1), *es = Es + nfn * K, *Xis = es + (size_t)nf * K;
  double *rinvs = Xis + nff * K;
  double *t = rinvs + (size_t)na * K;
  double *PG = t; t += nfn;             /* P Gam (nx x nf) */
  double *W = t; t += nff;
  double *Y = t; t += nff;
  double *L = t; t += nff;
  double *Li = t; t += nff;
  double *Mw = t; t += nff;
  double *Zi = t; t += nff;
  double *B1 = t; t += nff;
  double *YXY = t; t += nff;
  double *tmps = t; t += 3 * nff + 8;
  double *GR = t; t += (size_t)nf * na;
  double *X = t; t += nfn;               /* G R^-1 S (nf x nx) */
  double *YE = t; t += nfn;
  double *Om = t; t += nfn;
  double *XiOm = t; t += nfn;
  double *PA = t; t += nfn;              /* scratch nf x nx */
  double *Hx = t; t += nxx;
  double *APA = t; t += nxx;
  double *PAf = t; t += nxx;
  double *gPi = t; t += (size_t)nf * nfx;
  double *T3 = t; t += (size_t)nf * nfx;
  double *Psi = t; t += (size_t)nfx * nfx;
  double *Psii = t; t += (size_t)nfx * nfx;
  double *ptmp = t; t += 4 * (size_t)nfx * nfx + nfx + 8;
  double *vx = t; t += nx;
  double *vx2 = t; t += nx;
  double *vf = t; t += nf;
  double *vf2 = t; t += nf;
  double *va = t; t += na;
  double *va2 = t; t += na;
  double *nu0 = t; t += nfx + 1;
  int n_neg = 0, ret = 0;
  /* terminal cost-to-go: the held components' curvature moved into the gradient */
  double *P = Ps + nxx * K, *p0 = ps + (size_t)nx * K, *Pi = Pis + (size_t)nx * nfx * K;
  memcpy(P, Q + nxx * K, sizeof(double) * nxx);
  memcpy(p0, q + (size_t)nx * K, sizeof(double) * nx);
  for (int i = 0; i < nx; i++)
    for (int j = 0; j < nfx; j++) p0[i] += P[IDX(i, fidx[j], nx)] * e[j];
  for (int j = 0; j < nfx; j++)
    for (int i = 0; i < nx; i++) {
      P[IDX(i, fidx[j], nx)] = 0.0;
      P[IDX(fidx[j], i, nx)] = 0.0;
    }
  memset(Pi, 0, sizeof(double) * (size_t)nx * nfx);
  for (int j = 0; j < nfx; j++) Pi[IDX(fidx[j], j, nfx)] = 1.0;
  memset(Psi, 0, sizeof(double) * (size_t)nfx * nfx);
  for (int k = K - 1; k >= 0; k--) {
    const double *Ak = A + nxx * k, *Gk = G + (size_t)nf * na * k, *Sk = S + (size_t)na * nx * k;
    const double *ck = c + (size_t)nx * k, *rk = r + (size_t)na * k;
    double *Pn = Ps + nxx * (k + 1), *pn = ps + (size_t)nx * (k + 1);
    double *Pin = Pis + (size_t)nx * nfx * (k + 1);
    double *rinv = rinvs + (size_t)na * k;
    for (int a = 0; a < na; a++) rinv[a] = 1.0 / R[IDX(k, a, na)];
    /* PG = P Gam; W = Gam^T P Gam */
    for (int i = 0; i < nx; i++)
      for (int f = 0; f < nf; f++) {
        double s = 0.0;
        for (int m = 0; m < gcnt[f]; m++) s += Pn[IDX(i, grow[2 * f + m], nx)] * gval[2 * f + m];
        PG[IDX(i, f, nf)] = s;
      }
    for (int f = 0; f < nf; f++)
      for (int g = 0; g < nf; g++) {
        double s = 0.0;
        for (int m = 0; m < gcnt[f]; m++) s += gval[2 * f + m] * PG[IDX(grow[2 * f + m], g, nf)];
        W[IDX(f, g, nf)] = s;
      }
    /* E = Gam^T P A = PG^T A  (nf x nx) */
    double *Ek = Es + nfn * k, *ek = es + (size_t)nf * k;
    for (int f = 0; f < nf; f++)
      for (int i = 0; i < nx; i++) PA[IDX(f, i, nx)] = PG[IDX(i, f, nf)];
    x_a(nx, bs, nf, PA, nx, Ak, Ek, nx);
    /* pc = P c + p;  e = Gam^T pc */
    for (int i = 0; i < nx; i++) {
      double s = pn[i];
      const double *pi = Pn + IDX(i, 0, nx);
      for (int j = 0; j < nx; j++) s += pi[j] * ck[j];
      vx[i] = s;
    }
    for (int f = 0; f < nf; f++) {
      double s = 0.0;
      for (int m = 0; m < gcnt[f]; m++) s += gval[2 * f + m] * vx[grow[2 * f + m]];
      ek[f] = s;
    }
    /* GR = G R^-1, Y = GR G^T, X = GR S (only S's columns scol) */
    for (int f = 0; f < nf; f++)
      for (int a = 0; a < na; a++) GR[IDX(f, a, na)] = Gk[IDX(f, a, na)] * rinv[a];
    for (int f = 0; f < nf; f++)
      for (int g = 0; g <= f; g++) {
        double s = 0.0;
        const double *x1 = GR + IDX(f, 0, na), *x2 = Gk + IDX(g, 0, na);
        for (int a = 0; a < na; a++) s += x1[a] * x2[a];
        Y[IDX(f, g, nf)] = s;
        Y[IDX(g, f, nf)] = s;
      }
    memset(X, 0, sizeof(double) * nfn);
    for (int f = 0; f < nf; f++)
      for (int a = 0; a < na; a++) {
        double g = GR[IDX(f, a, na)];
        const double *sa = Sk + IDX(a, 0, nx);
        for (int j = 0; j < ns; j++) X[IDX(f, scol[j], nx)] += g * sa[scol[j]];
      }
    /* L L^T = Y; Mw = L^T W L; Z = I + Mw; Xi = L^-T Mw Z^-1 L^-1 */
    memcpy(L, Y, sizeof(double) * nff);
    if (chol(nf, L)) { ret = 3; goto done; }
    tri_inv(nf, L, Li);
    mm(nf, nf, nf, 1.0, W, nf, L, nf, 0.0, B1, nf);
    mtm(nf, nf, nf, 1.0, L, nf, B1, nf, 0.0, Mw, nf);
    symmetrize(nf, Mw);
    memcpy(B1, Mw, sizeof(double) * nff);
    for (int f = 0; f < nf; f++) B1[IDX(f, f, nf)] += 1.0;
    int neg = sym_inverse(nf, B1, Zi, tmps);
    if (neg < 0) { ret = 2; goto done; }
    n_neg += neg;
    double *Xik = Xis + nff * k;
    mm(nf, nf, nf, 1.0, Mw, nf, Zi, nf, 0.0, B1, nf);
    mm(nf, nf, nf, 1.0, B1, nf, Li, nf, 0.0, Zi, nf);
    mtm(nf, nf, nf, 1.0, Li, nf, Zi, nf, 0.0, Xik, nf);
    symmetrize(nf, Xik);
    /* Om = X + Y E; om = GR r + Y e */
    mm(nf, nx, nf, 1.0, Y, nf, Ek, nx, 0.0, YE, nx);
    for (size_t i = 0; i < nfn; i++) Om[i] = X[i] + YE[i];
    for (int f = 0; f < nf; f++) {
      double s = 0.0, s2 = 0.0;
      for (int a = 0; a < na; a++) s += GR[IDX(f, a, na)] * rk[a];
      for (int g = 0; g < nf; g++) s2 += Y[IDX(f, g, nf)] * ek[g];
      vf[f] = s;          /* GR r */
      vf2[f] = s + s2;    /* om */
    }
    /* Hx = S^T R^-1 S + X^T E + E^T X + E^T Y E - Om^T Xi Om */
    memset(Hx, 0, sizeof(double) * nxx);
    for (int a = 0; a < na; a++) {
      const double *sa = Sk + IDX(a, 0, nx);
      for (int i = 0; i < ns; i++) {
        double si = sa[scol[i]] * rinv[a];
        if (si == 0.0) continue;
        double *hi = Hx + IDX(scol[i], 0, nx);
        for (int j = 0; j < ns; j++) hi[scol[j]] += si * sa[scol[j]];
      }
    }
    mtm(nx, nx, nf, 1.0, X, nx, Ek, nx, 0.0, APA, nx);  /* X^T E */
    for (int i = 0; i < nx; i++)
      for (int j = 0; j < nx; j++) Hx[IDX(i, j, nx)] += APA[IDX(i, j, nx)] + APA[IDX(j, i, nx)];
    mtm(nx, nx, nf, 1.0, Ek, nx, YE, nx, 1.0, Hx, nx);
    mm(nf, nx, nf, 1.0, Xik, nf, Om, nx, 0.0, XiOm, nx);
    mtm(nx, nx, nf, -1.0, Om, nx, XiOm, nx, 1.0, Hx, nx);
    /* P_k = Q_k + A^T P A - Hx */
    double *Pk = Ps + nxx * k, *pk = ps + (size_t)nx * k;
    x_a(nx, bs, nx, Pn, nx, Ak, PAf, nx);
    at_x(nx, bs, nx, Ak, PAf, nx, APA, nx);
    const double *Qk = Q + nxx * k;
    for (size_t i = 0; i < nxx; i++) Pk[i] = Qk[i] + APA[i] - Hx[i];
    symmetrize(nx, Pk);
    /* hx = S^T R^-1 r + X^T e + E^T GR r + E^T Y e - Om^T Xi om;  p_k = q + A^T pc - hx */
    for (int a = 0; a < na; a++) va[a] = rinv[a] * rk[a];
    for (int i = 0; i < nx; i++) vx2[i] = 0.0;
    for (int a = 0; a < na; a++) {
      const double *sa = Sk + IDX(a, 0, nx);
      for (int j = 0; j < ns; j++) vx2[scol[j]] += sa[scol[j]] * va[a];
    }
    for (int g = 0; g < nf; g++) {
      double s = 0.0;
      for (int f = 0; f < nf; f++) s += Xik[IDX(g, f, nf)] * vf2[f];
      va2[g] = s;  /* Xi om */
    }
    for (int i = 0; i < nx; i++) {
      double s = vx2[i];
      for (int f = 0; f < nf; f++)
        s += X[IDX(f, i, nx)] * ek[f] + Ek[IDX(f, i, nx)] * (vf2[f]) - Om[IDX(f, i, nx)] * va2[f];
      vx2[i] = s;  /* hx  (E^T (GR r + Y e) = E^T om) */
    }
    at_x(nx, bs, 1, Ak, vx, 1, pk, 1);
    const double *qk = q + (size_t)nx * k;
    for (int i = 0; i < nx; i++) pk[i] += qk[i] - vx2[i];
    /* the terminal rows: Psi += (Gam^T Pi)^T (Y - Y Xi Y) Gam^T Pi;
       Pi_k = A^T Pi - Om^T (I - Xi Y) Gam^T Pi */
    double *Pik = Pis + (size_t)nx * nfx * k;
    if (nfx > 0) {
      for (int f = 0; f < nf; f++)
        for (int j = 0; j < nfx; j++) {
          double s = 0.0;
          for (int m = 0; m < gcnt[f]; m++) s += gval[2 * f + m] * Pin[IDX(grow[2 * f + m], j, nfx)];
          gPi[IDX(f, j, nfx)] = s;
        }
      mm(nf, nf, nf, 1.0, Xik, nf, Y, nf, 0.0, B1, nf);        /* Xi Y */
      mm(nf, nf, nf, -1.0, Y, nf, B1, nf, 0.0, YXY, nf);       /* -Y Xi Y */
      for (size_t i = 0; i < nff; i++) YXY[i] += Y[i];
      mm(nf, nfx, nf, 1.0, YXY, nf, gPi, nfx, 0.0, T3, nfx);
      mtm(nfx, nfx, nf, 1.0, gPi, nfx, T3, nfx, 1.0, Psi, nfx);
      mm(nf, nfx, nf, -1.0, B1, nf, gPi, nfx, 0.0, T3, nfx);   /* (I - Xi Y) gPi */
      for (size_t i = 0; i < (size_t)nf * nfx; i++) T3[i] += gPi[i];
      at_x(nx, bs, nfx, Ak, Pin, nfx, Pik, nfx);
      mtm(nx, nfx, nf, -1.0, Om, nx, T3, nfx, 1.0, Pik, nfx);
    }
  }
  /* forward passes: without nu (for the terminal step), then with it */
  int psi_neg = 0;
  for (int pass = (nfx > 0 ? 0 : 1); pass < 2; pass++) {
    memset(dx, 0, sizeof(double) * nx);
    for (int k = 0; k < K; k++) {
      const double *Ak = A + nxx * k, *Gk = G + (size_t)nf * na * k;
      const double *Sk = S + (size_t)na * nx * k, *ck = c + (size_t)nx * k;
      const double *Ek = Es + nfn * k, *Xik = Xis + nff * k, *rinv = rinvs + (size_t)na * k;
      const double *Pin = Pis + (size_t)nx * nfx * (k + 1);
      const double *dxk = dx + (size_t)nx * k;
      double *dx1 = dx + (size_t)nx * (k + 1), *dvk = dv + (size_t)na * k;
      /* p_{k+1} with nu */
      for (int i = 0; i < nx; i++) {
        double s = ps[IDX(k + 1, i, nx)];
        if (pass == 1) for (int j = 0; j < nfx; j++) s += Pin[IDX(i, j, nfx)] * nu[j];
        vx[i] = s;
      }
      /* e + Gam^T Pi nu, then E dx + that */
      for (int f = 0; f < nf; f++) {
        double s = es[IDX(k, f, nf)];
        if (pass == 1)
          for (int m = 0; m < gcnt[f]; m++) {
            const double *pr = Pin + IDX(grow[2 * f + m], 0, nfx);
            double u = 0.0;
            for (int j = 0; j < nfx; j++) u += pr[j] * nu[j];
            s += gval[2 * f + m] * u;
          }
        const double *ef = Ek + IDX(f, 0, nx);
        for (int i = 0; i < nx; i++) s += ef[i] * dxk[i];
        vf[f] = s;
      }
      /* hv = r + S dx + G^T vf; rh = R^-1 hv; dv = -rh + R^-1 G^T Xi G rh */
      const double *rk = r + (size_t)na * k;
      for (int a = 0; a < na; a++) {
        const double *sa = Sk + IDX(a, 0, nx);
        double s = rk[a];
        for (int j = 0; j < ns; j++) s += sa[scol[j]] * dxk[scol[j]];
        for (int f = 0; f < nf; f++) s += Gk[IDX(f, a, na)] * vf[f];
        va[a] = rinv[a] * s;
      }
      for (int f = 0; f < nf; f++) {
        double s = 0.0;
        const double *gf = Gk + IDX(f, 0, na);
        for (int a = 0; a < na; a++) s += gf[a] * va[a];
        vf2[f] = s;
      }
      for (int f = 0; f < nf; f++) {
        double s = 0.0;
        for (int g = 0; g < nf; g++) s += Xik[IDX(f, g, nf)] * vf2[g];
        vf[f] = s;
      }
      for (int a = 0; a < na; a++) {
        double s = 0.0;
        for (int f = 0; f < nf; f++) s += Gk[IDX(f, a, na)] * vf[f];
        dvk[a] = -va[a] + rinv[a] * s;
      }
      /* dx+ = A dx + Gam G dv + c */
      for (int f = 0; f < nf; f++) {
        double s = 0.0;
        const double *gf = Gk + IDX(f, 0, na);
        for (int a = 0; a < na; a++) s += gf[a] * dvk[a];
        vf2[f] = s;
      }
      for (int b0 = 0; b0 < nx; b0 += bs)
        for (int i = b0; i < b0 + bs; i++) {
          double s = ck[i];
          for (int l = b0; l < b0 + bs; l++) s += Ak[IDX(i, l, nx)] * dxk[l];
          dx1[i] = s;
        }
      for (int f = 0; f < nf; f++)
        for (int m = 0; m < gcnt[f]; m++) dx1[grow[2 * f + m]] += gval[2 * f + m] * vf2[f];
      /* lam_k = P_{k+1} dx+ + p_{k+1} */
      const double *Pn = Ps + nxx * (k + 1);
      double *lk = lam + (size_t)nx * k;
      for (int i = 0; i < nx; i++) {
        double s = vx[i];
        const double *pi = Pn + IDX(i, 0, nx);
        for (int j = 0; j < nx; j++) s += pi[j] * dx1[j];
        lk[i] = s;
      }
    }
    if (pass == 0) {
      /* nu = Psi^-1 (dx_K[fixed] - e) */
      memcpy(Psii, Psi, sizeof(double) * (size_t)nfx * nfx);
      symmetrize(nfx, Psii);
      memcpy(ptmp, Psii, sizeof(double) * (size_t)nfx * nfx);
      psi_neg = sym_inverse(nfx, ptmp, Psii, ptmp + (size_t)nfx * nfx);
      if (psi_neg < 0) { ret = 2; goto done; }
      for (int j = 0; j < nfx; j++) nu0[j] = dx[IDX(K, fidx[j], nx)] - e[j];
      for (int i = 0; i < nfx; i++) {
        double s = 0.0;
        for (int j = 0; j < nfx; j++) s += Psii[IDX(i, j, nfx)] * nu0[j];
        nu[i] = s;
      }
    }
  }
  if (n_neg != psi_neg) ret = 1;
  /* the terminal rows' multiplier as stated: nu + Q_K[f, f] e - (Q_K dx_K)[f] */
  for (int i = 0; i < nfx; i++) {
    const double *qr = Q + nxx * K + IDX(fidx[i], 0, nx);
    double s = 0.0;
    for (int j = 0; j < nfx; j++) s += qr[fidx[j]] * e[j];
    for (int j = 0; j < nx; j++) s -= qr[j] * dx[IDX(K, j, nx)];
    nu[i] += s;
  }
done:
  n_neg_out[0] = n_neg;
  n_neg_out[1] = psi_neg;
  free(mem);
  return ret;
}
