"""LMI design of the outer-loop gains (paper Theorem 1) and their independent verification."""
