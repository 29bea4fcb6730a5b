from sb3_dbrm.callbacks.bellman_residual import BellmanResidualCallback
from sb3_dbrm.callbacks.best_checkpoint import RestoreBestCheckpoint
from sb3_dbrm.callbacks.terminations import TerminationCounter
from sb3_dbrm.callbacks.thesis_eval import ThesisEvalCallback

__all__ = ["BellmanResidualCallback", "RestoreBestCheckpoint", "TerminationCounter", "ThesisEvalCallback"]
