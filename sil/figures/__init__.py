"""Figures of runs: the paper's Figs. 3-5, link events, overlays of several runs."""
