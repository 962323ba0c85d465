"""Examples written as a user of the package writes them (they import ``afsmc_jax`` as a user does, and nothing in
the package imports them): :mod:`afsmc_jax.examples.smc_pi`, the controller of docs/controllers.md."""
