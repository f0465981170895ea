"""What runs above the pipeline: the job (:mod:`.job`: open the log, run, write every
output and the report), its pre-pass (:mod:`.calibration`, the odometry time offset;
:mod:`.slam` runs it before the pipeline), the outputs (:mod:`.outputs`), checkpoints
(:mod:`.checkpoint`), batches of runs (:mod:`.batch`) and the generalization suite
(:mod:`.suite`, what ``tools/benchmark.py --suite`` runs)."""
