"""mot3d's runtime, the layer every process uses: bus, codecs, config, control, geometry, formats,
launcher, MCAP I/O. It imports nothing from `nodes/` or `mot3d/`."""
