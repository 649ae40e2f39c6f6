-- What a run cost and where it ran (the api crate's JobView.cpu_s and
-- .host; a results bundle carries both): the worker process's CPU seconds
-- over the run when it ran alone in its process (NULL: not measured), the
-- CPU model and the SIMD level. Results stored before read as unmeasured.
ALTER TABLE results ADD COLUMN cpu_s REAL;
ALTER TABLE results ADD COLUMN host_cpu TEXT;
ALTER TABLE results ADD COLUMN host_simd TEXT;
