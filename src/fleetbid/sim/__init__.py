"""The simulator: config and instances, generator, reference (the executable spec), JAX env."""
