"""The observer variants of the kernel (paper, improved, kalman) and their building blocks."""
