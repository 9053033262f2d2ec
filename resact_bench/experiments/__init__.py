"""Many runs at once: sweeps of agents x tasks x seeds (``sweep``) and the reproduction of the paper's tables
(``reproduce``), both through the agent files' contract (``resact_bench.agent_files``)."""
