"""The dashboard tests: a package, so that the demo and the browser they share (package-scoped
fixtures of support.dashboard) stop when these tests are done, not at the end of the run."""
