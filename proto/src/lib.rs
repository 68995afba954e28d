//! towline-proto: the `towline.v1` gRPC protocol (see `towline/v1/towline.proto`
//! for every message and field with units and frames) and its tonic code.
#![allow(missing_docs)]

pub mod auth;
pub mod codec;

/// Generated code of package `towline.v1`.
pub mod v1 {
    tonic::include_proto!("towline.v1");

    /// The encoded descriptors of `towline.v1`, for gRPC server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("towline_descriptor");
}
