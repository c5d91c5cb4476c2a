"""The command-line tools: ``cts_sim`` (sim), ``cts_bench`` (bench), ``node_bench``, ``wam_bench``, and the helpers
they and ``cts_demo`` (cts_ros.demo) share (common)."""
