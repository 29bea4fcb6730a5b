from sb3_dbrm.callbacks.bellman_residual import BellmanResidualCallback

__all__ = ["BellmanResidualCallback"]
