-- Early stopping ranked by a deterministic evaluation (the core's
-- sweep::RungScore::Eval): a curve point may carry the evaluation that the
-- best-agent rule eval_peak made at its episode count, a job knows whether
-- its rungs wait for such a point, and each decision records what it ranked
-- by. Every row stored before reads as it did: no evaluation, rungs on the
-- curve.
--
-- `curve_points.eval`: the deterministic training-split score carried by
-- the point (NULL: none).
ALTER TABLE curve_points ADD COLUMN eval REAL;
-- `jobs.pause_on_eval`: 1 when the job's rung is reached by a point that
-- carries an evaluation at or past `pause_at` (0: by any point there).
ALTER TABLE jobs ADD COLUMN pause_on_eval INTEGER NOT NULL DEFAULT 0 CHECK (pause_on_eval IN (0, 1));
-- `rung_decisions.measure`: what the score is the mean of, 'curve' or 'eval'.
ALTER TABLE rung_decisions ADD COLUMN measure TEXT NOT NULL DEFAULT 'curve' CHECK (measure IN ('curve', 'eval'));
