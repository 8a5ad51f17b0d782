//! How an S3 store finds its server: region, endpoint, addressing, credentials, timeouts.

use std::time::Duration;

/// How an [`S3Store`](super::S3Store) reaches its server; built from the AWS environment with
/// [`S3Config::from_env`] or filled in directly (tests, embedding programs).
#[derive(Clone)]
pub struct S3Config {
    /// Signing region (`AWS_REGION`, else `AWS_DEFAULT_REGION`, else `us-east-1`).
    pub region: String,
    /// Custom endpoint such as `http://127.0.0.1:9000` for MinIO (`AWS_ENDPOINT_URL_S3`,
    /// else `AWS_ENDPOINT_URL`); `None` uses AWS's regional endpoint.
    pub endpoint: Option<String>,
    /// Path-style addressing (`http://host/bucket/key`), which most S3-compatible servers
    /// need: on when an endpoint is set, forced by `RAYFARM_S3_PATH_STYLE=1` (or off by `=0`).
    pub path_style: bool,
    /// Static credentials from `AWS_ACCESS_KEY_ID`/`AWS_SECRET_ACCESS_KEY`/
    /// `AWS_SESSION_TOKEN`; `None` uses the SDK's default provider chain (profiles, web
    /// identity, container and instance roles).
    pub credentials: Option<StaticCredentials>,
    /// Time allowed to open a TCP (and TLS) connection.
    pub connect_timeout: Duration,
    /// Time allowed for one attempt of one request until the response headers arrive.
    pub attempt_timeout: Duration,
    /// Time allowed for one request including the SDK's retries.
    pub operation_timeout: Duration,
}

/// Fixed S3 credentials; `Debug` hides the secret so configs can be logged.
#[derive(Clone)]
pub struct StaticCredentials {
    /// Access key id (`AWS_ACCESS_KEY_ID`).
    pub access_key_id: String,
    /// Secret access key (`AWS_SECRET_ACCESS_KEY`).
    pub secret_access_key: String,
    /// Session token of temporary credentials (`AWS_SESSION_TOKEN`).
    pub session_token: Option<String>,
}

impl std::fmt::Debug for StaticCredentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StaticCredentials")
            .field("access_key_id", &self.access_key_id)
            .field("secret_access_key", &"<redacted>")
            .field(
                "session_token",
                &self.session_token.as_ref().map(|_| "<redacted>"),
            )
            .finish()
    }
}

impl std::fmt::Debug for S3Config {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("S3Config")
            .field("region", &self.region)
            .field("endpoint", &self.endpoint)
            .field("path_style", &self.path_style)
            .field("credentials", &self.credentials)
            .field("connect_timeout", &self.connect_timeout)
            .field("attempt_timeout", &self.attempt_timeout)
            .field("operation_timeout", &self.operation_timeout)
            .finish()
    }
}

impl S3Config {
    /// The configuration the process environment describes (see the field docs).
    pub fn from_env() -> Self {
        Self::from_lookup(|k| std::env::var(k).ok())
    }

    /// Like [`S3Config::from_env`] but reading variables through `var`, so a caller can
    /// apply an environment it holds (a child's, a test server's) without mutating its own.
    pub fn from_lookup(var: impl Fn(&str) -> Option<String>) -> Self {
        let get = |k: &str| var(k).filter(|v| !v.trim().is_empty());
        let region = get("AWS_REGION")
            .or_else(|| get("AWS_DEFAULT_REGION"))
            .unwrap_or_else(|| "us-east-1".to_string());
        let endpoint = get("AWS_ENDPOINT_URL_S3").or_else(|| get("AWS_ENDPOINT_URL"));
        let path_style = match get("RAYFARM_S3_PATH_STYLE").as_deref().map(str::trim) {
            Some("1" | "true" | "yes" | "on") => true,
            Some("0" | "false" | "no" | "off") => false,
            _ => endpoint.is_some(),
        };
        let credentials = match (get("AWS_ACCESS_KEY_ID"), get("AWS_SECRET_ACCESS_KEY")) {
            (Some(access_key_id), Some(secret_access_key)) => Some(StaticCredentials {
                access_key_id,
                secret_access_key,
                session_token: get("AWS_SESSION_TOKEN"),
            }),
            _ => None,
        };
        Self {
            region,
            endpoint,
            path_style,
            credentials,
            ..Self::default()
        }
    }
}

impl Default for S3Config {
    /// AWS in us-east-1 with the default credential chain and generous timeouts: 5 s to
    /// connect, 120 s per attempt (16 MiB at ~150 KiB/s), 600 s per request.
    fn default() -> Self {
        Self {
            region: "us-east-1".to_string(),
            endpoint: None,
            path_style: false,
            credentials: None,
            connect_timeout: Duration::from_secs(5),
            attempt_timeout: Duration::from_secs(120),
            operation_timeout: Duration::from_secs(600),
        }
    }
}
