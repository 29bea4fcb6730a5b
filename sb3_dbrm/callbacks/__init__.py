from sb3_dbrm.callbacks.bellman_residual import BellmanResidualCallback
from sb3_dbrm.callbacks.thesis_eval import ThesisEvalCallback

__all__ = ["BellmanResidualCallback", "ThesisEvalCallback"]
