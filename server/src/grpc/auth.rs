//! Credentials checked once per request, before any handler runs: the
//! `authorization: Bearer <token>` metadata names a principal, which must be
//! the one of the plane called (the spec opens to any). The principal goes into the request's
//! extensions for the handler.

use std::sync::Arc;

use tonic::{Request, Status};

use super::limiter::FailureLimiter;
use crate::host::credentials::Principal;
use crate::host::registry::Host;

/// The three planes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Plane {
    /// Operator credentials.
    Control,
    /// Seat credentials.
    Seat,
    /// Trainer credentials.
    Training,
    /// Any credential of the server (the spec).
    Spec,
}

/// The interceptor for one plane; bad credentials count against the
/// caller's address in `limiter`.
pub fn plane(
    host: Arc<Host>,
    plane: Plane,
    limiter: Arc<FailureLimiter>,
) -> impl FnMut(Request<()>) -> Result<Request<()>, Status> + Clone {
    move |mut req: Request<()>| {
        let addr = req.remote_addr().map(|a| a.ip());
        if let Some(left) = addr.and_then(|a| limiter.locked(a)) {
            return Err(Status::resource_exhausted(format!(
                "authorization: too many bad credentials from this address; retry in {:.0} s",
                left.as_secs_f32().ceil()
            )));
        }
        let checked = bearer(&req).and_then(|token| host.authenticate(token).map_err(super::to_status));
        let principal = match checked {
            Ok(p) => p,
            Err(status) => {
                if let Some(a) = addr {
                    limiter.fail(a);
                }
                return Err(status);
            }
        };
        let allowed = matches!(
            (plane, principal),
            (Plane::Control, Principal::Operator | Principal::Viewer)
                | (Plane::Training, Principal::Trainer)
                | (Plane::Seat, Principal::Seat(_))
                | (Plane::Spec, _)
        );
        if !allowed {
            let who = match principal {
                Principal::Operator => "an operator credential",
                Principal::Trainer => "a trainer credential",
                Principal::Viewer => "a viewer credential",
                Principal::Seat(_) => "a seat credential",
            };
            return Err(Status::permission_denied(format!(
                "{who} does not open the {plane:?} plane"
            )));
        }
        req.extensions_mut().insert(principal);
        Ok(req)
    }
}

/// Refuses a viewer on a control call that changes something: the viewer
/// credential lists, gets and watches only.
pub fn require_operator<T>(req: &Request<T>) -> Result<(), Status> {
    match req.extensions().get::<Principal>() {
        Some(Principal::Viewer) => Err(Status::permission_denied(
            "a viewer credential only lists, gets and watches episodes",
        )),
        _ => Ok(()),
    }
}

fn bearer<T>(req: &Request<T>) -> Result<&str, Status> {
    let value = req
        .metadata()
        .get("authorization")
        .ok_or_else(|| Status::unauthenticated("missing authorization metadata (Bearer <token>)"))?;
    let text = value
        .to_str()
        .map_err(|_| Status::unauthenticated("authorization metadata is not text"))?;
    text.strip_prefix("Bearer ")
        .ok_or_else(|| Status::unauthenticated("authorization metadata must be `Bearer <token>`"))
}

/// The principal the interceptor found (always present behind it).
pub fn principal<T>(req: &Request<T>) -> Result<Principal, Status> {
    req.extensions()
        .get::<Principal>()
        .copied()
        .ok_or_else(|| Status::unauthenticated("no credential"))
}
