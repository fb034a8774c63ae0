"""Fleet path planning under connectivity and coverage: pure computation, no I/O."""
