-- Each experiment keeps its whole spec as one JSON document, checked when it
-- was submitted and again whenever it is read (the api crate's
-- ExperimentSpec: names, budget, overrides, variant, best-agent rule,
-- reporting options). A row whose spec does not read back is an error.
ALTER TABLE experiments ADD COLUMN spec TEXT;
-- Whose hyperparameters the runs start from, and the best-agent rule they
-- resolve to (e.g. curve_peak, eval_peak:10000:500, final): Table 3 selects
-- and reports by them, and never mixes variants.
ALTER TABLE experiments ADD COLUMN variant TEXT NOT NULL DEFAULT 'paper';
ALTER TABLE experiments ADD COLUMN best TEXT NOT NULL DEFAULT 'curve_peak';

-- Experiments stored before: the paper's variant, the curve-peak rule.
UPDATE experiments SET spec = json_object(
    'algo', algo,
    'env', env,
    'seeds', seeds,
    'episodes', episodes,
    'overrides', json(overrides),
    'variant', 'paper',
    'best', NULL,
    'options', json_object(
        'curve_every', curve_every,
        'checkpoint_every', checkpoint_every,
        'eval_episodes', eval_episodes,
        'compare_rules', json('false')
    )
) WHERE spec IS NULL;
