"""Dense linear algebra on plain lists for the few-by-few systems of the hot path.

numpy's per-call overhead (microseconds per solve on a 2x2 or 4x4) dominates the reduction of
a small robot, so the integrator's solves are written out here: Gaussian elimination with
partial pivoting, which also gives the determinant (whose sign labels the assembly mode).
"""

from __future__ import annotations


def solve(a: list[list[float]], b: list[list[float]]) -> tuple[list[list[float]], float]:
    """(X, det A) with A X = B; A is n x n, B n x k (lists of rows). det = 0.0 and X empty
    when A is singular to working precision."""
    n = len(a)
    m = [list(row) + list(rhs) for row, rhs in zip(a, b, strict=True)]
    width = len(m[0]) if m else 0
    det = 1.0
    for c in range(n):
        p, best = c, abs(m[c][c])
        for r in range(c + 1, n):
            v = abs(m[r][c])
            if v > best:
                p, best = r, v
        pivot = m[p][c]
        if pivot == 0.0:
            return [], 0.0
        if p != c:
            m[c], m[p] = m[p], m[c]
            det = -det
        det *= pivot
        row_c = m[c]
        inv = 1.0 / pivot
        for r in range(c + 1, n):
            row = m[r]
            f = row[c] * inv
            if f != 0.0:
                for j in range(c, width):
                    row[j] -= f * row_c[j]
    x = [[0.0] * (width - n) for _ in range(n)]
    for r in range(n - 1, -1, -1):
        row = m[r]
        for j in range(width - n):
            s = row[n + j]
            for k in range(r + 1, n):
                s -= row[k] * x[k][j]
            x[r][j] = s / row[r]
    return x, det


def solve_vector(a: list[list[float]], b: list[float]) -> tuple[list[float], float]:
    """(x, det A) with A x = b for one right-hand side (solve's elimination, the same
    pivoting and operations on a vector); det = 0.0 and x empty when A is singular."""
    n = len(a)
    m = [list(row) for row in a]
    r = list(b)
    det = 1.0
    for c in range(n):
        p, best = c, abs(m[c][c])
        for i in range(c + 1, n):
            v = abs(m[i][c])
            if v > best:
                p, best = i, v
        pivot = m[p][c]
        if pivot == 0.0:
            return [], 0.0
        if p != c:
            m[c], m[p] = m[p], m[c]
            r[c], r[p] = r[p], r[c]
            det = -det
        det *= pivot
        row_c = m[c]
        inv = 1.0 / pivot
        for i in range(c + 1, n):
            row = m[i]
            f = row[c] * inv
            if f != 0.0:
                for j in range(c, n):
                    row[j] -= f * row_c[j]
                r[i] -= f * r[c]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        row = m[i]
        s = r[i]
        for k in range(i + 1, n):
            s -= row[k] * x[k]
        x[i] = s / row[i]
    return x, det


def determinant(a: list[list[float]]) -> float:
    """det A by solve's elimination (0.0 when singular to working precision)."""
    return solve_vector(a, [0.0] * len(a))[1]

