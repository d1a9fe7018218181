"""nsrl: neurosymbolic learning of policies that are small programs.

State-machine policies learned by adaptive teaching, verified by interval reachability,
and neurosymbolic transformers whose attention is a program.
"""

__version__ = "0.1.0"
