//! The OpenAPI 3.1 document of the REST API, written by hand: the API is
//! small, and a hand-written document says exactly what CONTRACT.md says.

use serde_json::{json, Value};

fn ok(description: &str, schema: Value) -> Value {
    json!({ "description": description, "content": { "application/json": { "schema": schema } } })
}

fn error(description: &str) -> Value {
    ok(description, json!({ "$ref": "#/components/schemas/Error" }))
}

fn id_param(name: &str) -> Value {
    json!({ "name": name, "in": "path", "required": true, "schema": { "type": "integer" } })
}

/// The document served at `/api/v1/openapi.json`.
pub fn document() -> Value {
    let auth = json!([{ "bearer": [] }]);
    let blob = json!({ "description": "a file", "content": { "application/octet-stream": {} } });
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "rlflow",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Train and judge reinforcement-learning agents that navigate in flows. Scores are Z/(vT). \
                            Writes need `Authorization: Bearer TOKEN`. Workers use the gRPC API (proto/rlflow.proto) on the same port."
        },
        "components": {
            "securitySchemes": { "bearer": { "type": "http", "scheme": "bearer" } },
            "schemas": {
                "Error": { "type": "object", "required": ["error"], "properties": { "error": { "type": "string" } } },
                "Submit": {
                    "type": "object", "required": ["algo", "env", "seeds"], "additionalProperties": false,
                    "properties": {
                        "algo": { "type": "string", "enum": ["ql", "a2c", "ppo"], "description": "any case" },
                        "env": { "type": "string", "enum": ["TGV", "ABC", "TURB"], "description": "any case" },
                        "seeds": { "type": "integer", "minimum": 1, "maximum": crate::spec::MAX_SEEDS },
                        "episodes": { "type": "integer", "minimum": 1, "maximum": crate::spec::MAX_EPISODES,
                                      "description": "training budget per seed; default: the preset's" },
                        "overrides": {
                            "description": "KEY=VALUE overrides of the environment and the algorithm's hyperparameters: \
                                            a list of \"KEY=VALUE\" (applied in order) or an object (applied in key order)",
                            "oneOf": [
                                { "type": "array", "items": { "type": "string" } },
                                { "type": "object", "additionalProperties": { "type": ["string", "number", "boolean"] } }
                            ]
                        },
                        "curve_every": { "type": "integer", "minimum": 1, "description": "episodes between curve points" },
                        "checkpoint_every": { "type": "integer", "minimum": 1, "description": "episodes between checkpoints" },
                        "eval_episodes": { "type": "integer", "minimum": 1, "description": "episodes to evaluate the best agent" }
                    }
                },
                "Job": {
                    "type": "object",
                    "required": ["id", "state", "episodes_done", "episodes_total", "attempts"],
                    "properties": {
                        "id": { "type": "integer" }, "experiment_id": { "type": "integer" }, "seed": { "type": "integer" },
                        "state": { "type": "string", "enum": ["queued", "running", "succeeded", "failed", "cancelled"] },
                        "episodes_done": { "type": "integer" }, "episodes_total": { "type": "integer" },
                        "attempts": { "type": "integer" }, "max_attempts": { "type": "integer" },
                        "error": { "type": ["string", "null"] },
                        "eval_mean": { "type": ["number", "null"] }, "eval_ci95": { "type": ["number", "null"] },
                        "best_episode": { "type": ["integer", "null"] }
                    }
                },
                "Experiment": {
                    "type": "object", "required": ["experiment_id", "jobs"],
                    "properties": {
                        "experiment_id": { "type": "integer" }, "algo": { "type": "string" }, "env": { "type": "string" },
                        "seeds": { "type": "integer" }, "episodes": { "type": "integer" },
                        "state": { "type": "string", "enum": ["running", "done"] },
                        "jobs": { "type": "array", "items": { "$ref": "#/components/schemas/Job" } }
                    }
                },
                "Cell": {
                    "type": "object", "required": ["mean", "ci95", "seeds"],
                    "properties": {
                        "mean": { "type": ["number", "null"] }, "ci95": { "type": ["number", "null"] },
                        "seeds": { "type": ["integer", "null"] }, "normalized": { "type": ["number", "null"] },
                        "iqm": { "type": "number" }, "iqm_ci95": { "type": "array", "items": { "type": "number" } },
                        "best_seed": { "type": "integer" }, "job_id": { "type": "integer" }, "tau": { "type": "number" },
                        "note": { "type": "string" }
                    }
                }
            }
        },
        "paths": {
            "/api/v1/health": { "get": { "summary": "liveness", "responses": { "200": ok("ok", json!({ "type": "object" })) } } },
            "/api/v1/experiments": {
                "get": { "summary": "list experiments with their jobs",
                         "responses": { "200": ok("experiments", json!({ "type": "object", "properties": {
                             "experiments": { "type": "array", "items": { "$ref": "#/components/schemas/Experiment" } } } })) } },
                "post": {
                    "summary": "submit an experiment (one job per seed)", "security": auth,
                    "requestBody": { "required": true, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Submit" } } } },
                    "responses": {
                        "201": ok("submitted", json!({ "type": "object", "properties": {
                            "experiment_id": { "type": "integer" }, "jobs": { "type": "array", "items": { "type": "integer" } } } })),
                        "400": error("not JSON, or body too large"), "401": error("no or wrong token"),
                        "415": error("not application/json"), "422": error("invalid submission")
                    }
                }
            },
            "/api/v1/experiments/{id}": {
                "get": { "summary": "one experiment with its jobs", "parameters": [id_param("id")],
                         "responses": { "200": ok("the experiment", json!({ "$ref": "#/components/schemas/Experiment" })), "404": error("no such experiment") } }
            },
            "/api/v1/experiments/{id}/curves": {
                "get": { "summary": "every job's learning curve (episode strictly increasing, score the moving average of Z/(vT))",
                         "parameters": [id_param("id")],
                         "responses": { "200": ok("curves", json!({ "type": "object", "properties": { "jobs": { "type": "array", "items": {
                             "type": "object", "properties": { "job_id": { "type": "integer" }, "seed": { "type": "integer" },
                             "points": { "type": "array", "items": { "type": "object", "properties": {
                                 "episode": { "type": "integer" }, "score": { "type": ["number", "null"] } } } } } } } } })),
                             "404": error("no such experiment") } }
            },
            "/api/v1/experiments/{id}/cancel": {
                "post": { "summary": "cancel the unfinished jobs; running workers stop at their next heartbeat", "security": auth,
                          "parameters": [id_param("id")],
                          "responses": { "200": ok("cancelled", json!({ "type": "object" })), "401": error("no or wrong token"), "404": error("no such experiment") } }
            },
            "/api/v1/jobs/{id}": {
                "get": { "summary": "one job", "parameters": [id_param("id")],
                         "responses": { "200": ok("the job", json!({ "$ref": "#/components/schemas/Job" })), "404": error("no such job") } }
            },
            "/api/v1/jobs/{id}/model": {
                "get": { "summary": "the best agent of a succeeded job (saved-model file)", "parameters": [id_param("id")],
                         "responses": { "200": blob.clone(), "404": error("no model") } }
            },
            "/api/v1/jobs/{id}/checkpoint": {
                "get": { "summary": "the job's last checkpoint (header x-episodes-done)", "parameters": [id_param("id")],
                         "responses": { "200": blob.clone(), "404": error("no checkpoint") } }
            },
            "/api/v1/table": {
                "get": { "summary": "Table 3: per env, the best agent of each algorithm and the baselines",
                         "responses": { "200": ok("the table", json!({ "type": "object", "properties": {
                             "rows": { "type": "array", "items": { "type": "object", "properties": {
                                 "env": { "type": "string" },
                                 "ppo": { "$ref": "#/components/schemas/Cell" }, "a2c": { "$ref": "#/components/schemas/Cell" },
                                 "ql": { "$ref": "#/components/schemas/Cell" }, "surf": { "$ref": "#/components/schemas/Cell" },
                                 "surf-discrete": { "$ref": "#/components/schemas/Cell" }, "naive": { "$ref": "#/components/schemas/Cell" } } } },
                             "aggregate": { "type": "object" } } })) } }
            },
            "/api/v1/events": {
                "get": {
                    "summary": "server-sent events: one whenever the queue changed (experiment submitted or cancelled, \
                                job state, progress, curve points, result, baseline); at most one per 250 ms per client",
                    "description": "`text/event-stream`. On connecting, `event: hello` with the current change; then \
                                    `event: change` after writes, coalesced (the data is the latest change; none is lost, \
                                    `seq` counts every write since the server started). A `: keep-alive` comment every 15 s \
                                    while quiet. Events carry no state: clients refetch what they show. The stream ends \
                                    when the server shuts down.",
                    "responses": { "200": { "description": "an endless event stream", "content": { "text/event-stream": {
                        "schema": { "type": "object", "description": "the data of each event", "required": ["seq", "kind"],
                                    "properties": { "seq": { "type": "integer" },
                                                    "kind": { "type": "string", "enum": ["start", "submitted", "cancelled", "job",
                                                              "progress", "curve", "result", "baseline"] } } } } } } }
                }
            },
            "/api/v1/datasets/turb": {
                "get": { "summary": "the TURB dataset file (header x-sha256)", "responses": { "200": blob, "404": error("no dataset here") } }
            },
            "/api/v1/openapi.json": { "get": { "summary": "this document", "responses": { "200": ok("OpenAPI", json!({ "type": "object" })) } } }
        }
    })
}
