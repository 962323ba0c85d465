"""Files, provenance and host devices: what the studies and the app share outside JAX."""
