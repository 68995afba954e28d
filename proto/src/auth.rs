//! The client side of towline.v1's credential: `authorization: Bearer
//! <token>` on every call of a channel (docs/protocol.md).

use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::{Request, Status};

/// An interceptor that sends one token (or, for tests of refusal, none).
#[derive(Clone, Debug)]
pub struct Bearer(Option<MetadataValue<Ascii>>);

/// A token that cannot travel as gRPC metadata (not visible ASCII).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InvalidToken;

impl std::fmt::Display for InvalidToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the token is not valid gRPC metadata (visible ASCII only)")
    }
}

impl std::error::Error for InvalidToken {}

impl Bearer {
    /// Sends `token`.
    pub fn new(token: &str) -> Result<Self, InvalidToken> {
        format!("Bearer {token}")
            .parse()
            .map(|v| Self(Some(v)))
            .map_err(|_| InvalidToken)
    }

    /// Sends no credential.
    pub fn none() -> Self {
        Self(None)
    }

    /// The `authorization` value, for a request built by hand.
    pub fn value(&self) -> Option<&MetadataValue<Ascii>> {
        self.0.as_ref()
    }
}

impl Interceptor for Bearer {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_interceptor_sends_the_token_or_nothing() {
        let mut b = Bearer::new("abc123").expect("token");
        let req = b.call(Request::new(())).expect("call");
        assert_eq!(
            req.metadata().get("authorization").map(|v| v.to_str().ok()),
            Some(Some("Bearer abc123"))
        );
        let req = Bearer::none().call(Request::new(())).expect("call");
        assert!(req.metadata().get("authorization").is_none());
        assert_eq!(Bearer::new("bad\ntoken").err(), Some(InvalidToken));
    }
}
