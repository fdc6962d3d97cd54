"""The command line, ``python -m c2f``: argument parsing only (:mod:`~c2f.cli.main` for models and
benchmarks, :mod:`~c2f.cli.data` for the data commands, :mod:`~c2f.cli.options` for the shared
options and number types) and the demo (:mod:`~c2f.cli.demo`). Each command calls one library
function; the library never imports this package."""
