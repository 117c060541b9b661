"""tubedagger: interactive imitation learning with stochastic reach-tubes (TubeDAgger)."""

__version__ = "0.1.0"
