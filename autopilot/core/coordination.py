"""Coordination laws of the paper, Sec. 4: graph Laplacian, eqs. (12)-(15).

gamma_i is the path parameter of vehicle i (centre-lane arc length [m]); vehicles
are coordinated when their gammas are equal. Neighbour sets follow an undirected
topology (communication is bidirectional, Sec. 4).

These functions are pure; ``autopilot.core.coordinator`` holds the state between
ticks (estimates, sequence numbers) and calls them.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np


def adjacency(ids: Sequence[int], edges: Iterable[tuple[int, int]]) -> np.ndarray:
    """Symmetric 0/1 adjacency matrix A over ``ids`` (in that order)."""
    index = {v: k for k, v in enumerate(ids)}
    a = np.zeros((len(ids), len(ids)))
    for i, j in edges:
        if i == j:
            raise ValueError(f"self-loop on vehicle {i}")
        a[index[i], index[j]] = a[index[j], index[i]] = 1.0
    return a


def normalized_laplacian(ids: Sequence[int], edges: Iterable[tuple[int, int]]) -> np.ndarray:
    """Eq. (12): L = D^-1 (D - A), the normalized graph Laplacian.

    Row i is gamma_i - mean of its neighbours' gammas, so L 1 = 0. Every vehicle
    needs at least one neighbour (D invertible).
    """
    a = adjacency(ids, edges)
    deg = a.sum(axis=1)
    if np.any(deg == 0):
        lonely = [ids[k] for k in np.flatnonzero(deg == 0)]
        raise ValueError(f"vehicles {lonely} have no neighbour: D is singular")
    return (np.diag(deg) - a) / deg[:, None]


def coordination_error(laplacian: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Eq. (12): xi = L gamma (one entry per vehicle, [m])."""
    return laplacian @ gamma


def smallest_nonzero_eigenvalue(laplacian: np.ndarray) -> float:
    """L_2 of Proposition 5 (L is similar to a symmetric matrix: real eigenvalues)."""
    ev = np.sort(np.linalg.eigvals(laplacian).real)
    return float(ev[ev > 1e-9][0])


def correction_speed(gamma_i: float, neighbour_gammas: Sequence[float], k_xi: float) -> float:
    """Eq. (13) row i with measured gammas, or eq. (15) row i with estimates:

        v_tilde_d,i = -k_xi (gamma_i - (1/|N_i|) sum_j gamma_j)   [m/s]

    Eq. (15) is the same expression with gamma_j replaced by the estimate
    gamma_hat_j: gamma_i itself is always the vehicle's own, exact value.
    """
    return -k_xi * (gamma_i - sum(neighbour_gammas) / len(neighbour_gammas))


def sparse_rows(laplacian) -> list[list[tuple[int, float]]]:
    """Rows of a Laplacian as (column, weight) pairs of its non-zero entries."""
    return [[(j, float(w)) for j, w in enumerate(row) if w != 0.0] for row in laplacian]


def estimator_rates(gamma_hat: Sequence[float], rows: Sequence[Sequence[tuple[int, float]]],
                    v_bar: Sequence[float], k_xi: float) -> list[float]:
    """Eq. (14): gamma_hat_dot = v_bar_d(gamma_hat) - k_xi L gamma_hat.

    ``rows`` is the Laplacian of the graph the estimation block spans (the whole
    fleet, or one link) in ``sparse_rows`` form; ``v_bar`` the desired speed at each
    estimate [m/s].
    """
    out = []
    for v, row in zip(v_bar, rows):
        acc = 0.0
        for j, w in row:
            acc += w * gamma_hat[j]
        out.append(v - k_xi * acc)
    return out


LINK_BLOCKS = ("anchor", "per_link", "degree", "nominal")


def link_block_rows(kind: str, a: int, b: int,
                    neighbours_of: dict[int, Sequence[int]]) -> list[list[float]]:
    """Matrix M of the estimation block of the link {a, b}, over (gamma_hat_a, gamma_hat_b):

        gamma_hat_dot = v_bar_d(gamma_hat) - k_xi M gamma_hat       (eq. 14 on one link)

    M uses only what both ends know: the topology, not the other links' estimates.
    Row of vehicle m, whose other end is n (d_m: m's number of neighbours):
    - ``per_link``: [1, -1], the link's own Laplacian (Sec. 4.3 read literally): m
      converges onto n, although its real law (15) pulls it toward all its neighbours;
    - ``degree``: [1, -1] / d_m, the weight the real law gives this link, the terms of
      m's unseen neighbours taken as zero;
    - ``nominal``: [0, 0], pure prediction gamma_hat_dot = v_bar_d from the last reset;
    - ``anchor``: ``nominal``, except where row m of eq. (15) is known exactly and
      consistent: m a leaf (n its only neighbour) of a star centred on n (every
      neighbour of n a leaf). Then [1, -1]: every leaf converges onto the centre's
      anchored estimate, the one value all the centre's links share, and so does the
      centre's real gamma; the own-estimate errors decay and the coordination error
      with them (no dead zone; docs/coordination-estimators.md).
    """
    if kind not in LINK_BLOCKS:
        raise ValueError(f"link block {kind!r}: expected one of {', '.join(LINK_BLOCKS)}")
    rows = []
    for m, n in ((a, b), (b, a)):
        d = len(neighbours_of[m])
        star_leaf = d == 1 and all(len(neighbours_of[x]) == 1 for x in neighbours_of[n])
        w = {"per_link": 1.0, "degree": 1.0 / d, "nominal": 0.0,
             "anchor": 1.0 if star_leaf else 0.0}[kind]
        rows.append([w, -w] if m == a else [-w, w])
    return rows


def should_broadcast(gamma_i: float, gamma_hat_i: float, epsilon2: float) -> bool:
    """Sec. 4.2 trigger: broadcast when |gamma_i - gamma_hat_i| >= epsilon^2."""
    return abs(gamma_i - gamma_hat_i) >= epsilon2
