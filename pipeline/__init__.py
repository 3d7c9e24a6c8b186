"""mot3d shared runtime: bus, codecs, geometry, formats, launcher and the `mot3d` command line."""
