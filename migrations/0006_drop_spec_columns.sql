-- The seeds, submitted budget, overrides and reporting options of an
-- experiment live in its spec (0002); these columns repeated them and were
-- written but never read. `episodes_total` (the resolved budget), `algo`,
-- `env`, `variant` and `best` stay: queries select and join on them.
ALTER TABLE experiments DROP COLUMN seeds;
ALTER TABLE experiments DROP COLUMN episodes;
ALTER TABLE experiments DROP COLUMN overrides;
ALTER TABLE experiments DROP COLUMN curve_every;
ALTER TABLE experiments DROP COLUMN checkpoint_every;
ALTER TABLE experiments DROP COLUMN eval_episodes;
