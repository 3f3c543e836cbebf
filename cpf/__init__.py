"""The ``cpf`` command line: the roof. It imports every layer below and nothing imports
it (the node processes are started through ``sil.runner.nodes``)."""
