"""``python -m icrl_bench`` is the ``icrl-bench`` command."""

from icrl_bench.cli.main import main

main()
