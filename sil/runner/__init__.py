"""Runs: in-process (the nodes without transports), the multi-process harness that
starts, supervises and merges node processes, and the node entry point."""
