"""What the system measures and reports, above the processes: the paper's experiments
(`experiment`) and their report (`report`), on the statistics primitives (`statistics`) and
the paper's numbers (`paper`); the benchmarks (`bench`, `roundtrip`)."""
