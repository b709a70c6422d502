"""The benchmarks: the whole simulator's throughput (:mod:`.throughput`, ``python -m hydrojax.bench``), the vehicle
step alone (:mod:`.vehicle`, ``python -m hydrojax.bench.vehicle``) and FASTSim 3's own conventional car timed the
same way (:mod:`.fastsim_timing`, with the optional extra ``bench``). Benchmarks, not tests: run them on an idle
machine; the suite only checks their files and keys."""
