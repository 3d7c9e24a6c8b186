"""mot3d, the application: the `mot3d` command line, its commands and benchmarks, the dataset run
(launch configuration + collector) and the monitor view. It sits on top of the nodes (`nodes/`)
and the runtime (`pipeline/`) and is the only layer that may import both."""
