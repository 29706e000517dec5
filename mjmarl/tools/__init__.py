"""The top layer: the ``mjmarl`` command line (:mod:`.cli`), training runs that
write one run folder for every algorithm (:mod:`.runs`) and throughput
benchmarks (:mod:`.bench`)."""
