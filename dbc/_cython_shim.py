"""Stand-in for the `cython` module where Cython is not installed: the kernel modules (dbc/layout.py,
estimator/kernel/) then run as plain Python (docs/architecture.md, "Compiled kernel"). Only what the
kernel's .py files use: `compiled`, and `cast` to a C integer type (plain: int(), truncating as the real
Cython's pure-Python mode does). tests/test_kernel_shim.py holds it to every `cython.NAME` the kernel uses."""
compiled = False
longlong = int
int = int  # noqa: A001 - the C type's name, as `cython.int`


def cast(type_, value):
    return type_(value)
