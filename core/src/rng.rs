//! The random generator of the whole project.

/// The random generator used everywhere in the world and by sampling
/// policies: small, fast and stable across platforms and crate versions of
/// `rand`.
pub type WorldRng = rand_pcg::Pcg64Mcg;
