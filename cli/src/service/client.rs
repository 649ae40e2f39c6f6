//! A small REST client: JSON in and out, server errors as one-line messages.

use anyhow::{anyhow, bail, Context, Result};
use serde_json::Value;

use super::Conn;

#[derive(Debug, Clone)]
pub struct Client {
    http: reqwest::Client,
    base: String,
    token: Option<String>,
}

impl Client {
    pub fn new(conn: &Conn) -> Self {
        Self {
            http: reqwest::Client::new(),
            base: conn.server.trim_end_matches('/').to_string(),
            token: conn.token.clone(),
        }
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn answer(&self, r: reqwest::Response, what: &str) -> Result<Value> {
        let status = r.status();
        let body: Value = r.json().await.unwrap_or(Value::Null);
        if status.is_success() {
            return Ok(body);
        }
        let msg = body["error"].as_str().map(str::to_string).unwrap_or_else(|| status.to_string());
        bail!("{what}: {msg} ({})", status.as_u16())
    }

    pub async fn get(&self, path: &str) -> Result<Value> {
        let r = self.http.get(self.url(path)).send().await.with_context(|| format!("cannot reach {}", self.base))?;
        self.answer(r, &format!("GET {path}")).await
    }

    pub async fn post(&self, path: &str, body: &Value) -> Result<Value> {
        let token =
            self.token.as_deref().ok_or_else(|| anyhow!("this needs a token: pass --token or set RLFLOW_TOKEN"))?;
        let r = self
            .http
            .post(self.url(path))
            .bearer_auth(token)
            .json(body)
            .send()
            .await
            .with_context(|| format!("cannot reach {}", self.base))?;
        self.answer(r, &format!("POST {path}")).await
    }
}
