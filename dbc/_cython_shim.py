"""Stand-in for the `cython` module where Cython is not installed: the kernel modules (dbc/layout.py,
estimator/kernel/) then run as plain Python (docs/architecture.md, "Compiled kernel"). Only what the
kernel's .py files use: `compiled`, and `cast` to a C integer type (plain: int())."""
compiled = False
longlong = int


def cast(type_, value):
    return type_(value)
