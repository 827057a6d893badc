"""The benchmarks that span the whole stack (`teleop bench latency`) and the `bench`
command that runs every part's benchmark by name."""
