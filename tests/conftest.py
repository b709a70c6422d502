import jax

# float64 is available for the checks that need it; components keep the dtype of their inputs, and float32
# checks cast their inputs explicitly (see tests/helpers.py).
jax.config.update("jax_enable_x64", True)
