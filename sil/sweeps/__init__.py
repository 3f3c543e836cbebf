"""Sweeps (``cpf sweep``): the plan, a local pool, a Dask pool and the summary."""
