import os

# Tests run on the CPU with XLA's default single-device setup, whatever the machine has.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
