"""Who receives a vehicle's gamma messages: the topology, seen by the estimator in use.

With the per-link estimators (``anchor``, ``per_link``, ``degree``, ``nominal``)
only neighbours hear a vehicle (the paper's Sec. 6 topology is honoured). The
``fleet`` estimator (eq. 14 over the whole fleet) needs every copy of gamma_hat to
see every reset, so its broadcasts reach every vehicle; the control law still uses
neighbours only (docs/design.md section 6).
"""
from __future__ import annotations


def delivery_sets(neighbours_of: dict[int, tuple[int, ...]], estimator: str) -> dict[int, tuple[int, ...]]:
    if estimator == "fleet":
        ids = sorted(neighbours_of)
        return {i: tuple(j for j in ids if j != i) for i in ids}
    return {i: tuple(sorted(nb)) for i, nb in neighbours_of.items()}
