//! A small REST client over the `rlflow-api` types: the same structs the
//! server's handlers take and return, so a body cannot drift from the
//! server's. Server errors become one-line messages.

use anyhow::{anyhow, bail, Context, Result};
use serde::de::DeserializeOwned;
use serde::Serialize;

use super::Conn;

#[derive(Debug, Clone)]
pub struct Client {
    http: reqwest::Client,
    base: String,
    token: Option<String>,
}

impl Client {
    /// A client of `conn.server`: clear text for `http://`, TLS verified
    /// against `conn.ca_file` (else the system's roots) for `https://`,
    /// never one for the other.
    pub fn new(conn: &Conn) -> Result<Self> {
        let http = match rlflow_tls::Scheme::of(&conn.server).map_err(anyhow::Error::msg)? {
            rlflow_tls::Scheme::Http => reqwest::Client::builder().https_only(false),
            rlflow_tls::Scheme::Https => {
                let tls = rlflow_tls::client_config(conn.ca_file.as_deref(), &[b"http/1.1"])?;
                reqwest::Client::builder().tls_backend_preconfigured(tls).https_only(true)
            }
        };
        Ok(Self {
            http: http.build().context("cannot set up the HTTP client")?,
            base: conn.server.trim_end_matches('/').to_string(),
            token: conn.token.clone(),
        })
    }

    /// A request that did not get an answer: why, on one line, with what
    /// to do when it is a TLS mismatch.
    fn unreachable(&self, e: reqwest::Error) -> anyhow::Error {
        let scheme = rlflow_tls::Scheme::of(&self.base).unwrap_or(rlflow_tls::Scheme::Http);
        anyhow!("cannot reach {}: {}", self.base, rlflow_tls::describe(scheme, &e))
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn answer<T: DeserializeOwned>(&self, r: reqwest::Response, what: &str) -> Result<T> {
        let status = r.status();
        let bytes = r.bytes().await.with_context(|| format!("{what}: cannot read the answer"))?;
        if status.is_success() {
            return serde_json::from_slice(&bytes).with_context(|| format!("{what}: unexpected answer"));
        }
        let msg = serde_json::from_slice::<rlflow_api::ErrorBody>(&bytes)
            .map(|e| e.error)
            .unwrap_or_else(|_| status.to_string());
        bail!("{what}: {msg} ({})", status.as_u16())
    }

    /// A GET, with the token when there is one: a server that listens
    /// beyond loopback keeps its reads behind it.
    fn read(&self, path: &str) -> reqwest::RequestBuilder {
        let r = self.http.get(self.url(path));
        match self.token.as_deref() {
            Some(token) => r.bearer_auth(token),
            None => r,
        }
    }

    pub async fn get<T: DeserializeOwned>(&self, path: &str) -> Result<T> {
        let r = self.read(path).send().await.map_err(|e| self.unreachable(e))?;
        self.answer(r, &format!("GET {path}")).await
    }

    /// The raw body of a GET (a saved model, a checkpoint).
    pub async fn get_bytes(&self, path: &str) -> Result<Vec<u8>> {
        let r = self.read(path).send().await.map_err(|e| self.unreachable(e))?;
        let status = r.status();
        let bytes = r.bytes().await.with_context(|| format!("GET {path}: cannot read the answer"))?;
        if !status.is_success() {
            let msg = serde_json::from_slice::<rlflow_api::ErrorBody>(&bytes)
                .map(|e| e.error)
                .unwrap_or_else(|_| status.to_string());
            bail!("GET {path}: {msg} ({})", status.as_u16());
        }
        Ok(bytes.to_vec())
    }

    /// Every experiment, oldest first, read a page at a time (the largest
    /// page the server gives), so that no answer grows with the database.
    pub async fn experiments(&self) -> Result<Vec<rlflow_api::ExperimentView>> {
        let mut all = Vec::new();
        let mut cursor = 0;
        loop {
            let page: rlflow_api::ExperimentPage =
                self.get(&format!("/api/v1/experiments?limit={}&cursor={cursor}", rlflow_api::MAX_PAGE)).await?;
            all.extend(page.items);
            match page.next_cursor {
                Some(next) => cursor = next,
                None => return Ok(all),
            }
        }
    }

    pub async fn post<B: Serialize, T: DeserializeOwned>(&self, path: &str, body: &B) -> Result<T> {
        let token =
            self.token.as_deref().ok_or_else(|| anyhow!("this needs a token: pass --token or set RLFLOW_TOKEN"))?;
        let r = self
            .http
            .post(self.url(path))
            .bearer_auth(token)
            .json(body)
            .send()
            .await
            .map_err(|e| self.unreachable(e))?;
        self.answer(r, &format!("POST {path}")).await
    }
}
