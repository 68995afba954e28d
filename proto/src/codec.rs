//! The protobuf codec of every towline.v1 service: prost's, except that a
//! message that does not decode is INVALID_ARGUMENT (the caller sent bytes
//! that are not the message) instead of prost's INTERNAL, which towline
//! reserves for a contained failure of one episode (docs/protocol.md).

use std::marker::PhantomData;

use prost::Message;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic::Status;
use tonic_prost::{ProstDecoder, ProstEncoder};

/// prost's codec with INVALID_ARGUMENT for undecodable messages.
#[derive(Debug, Clone, Copy)]
pub struct ArgumentCodec<T, U> {
    _pd: PhantomData<(T, U)>,
}

impl<T, U> Default for ArgumentCodec<T, U> {
    fn default() -> Self {
        Self { _pd: PhantomData }
    }
}

impl<T, U> Codec for ArgumentCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = ArgumentDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstEncoder::default()
    }

    fn decoder(&mut self) -> Self::Decoder {
        ArgumentDecoder(ProstDecoder::default())
    }
}

/// prost's decoder, its decode errors INVALID_ARGUMENT.
#[derive(Debug, Clone)]
pub struct ArgumentDecoder<U>(ProstDecoder<U>);

impl<U: Message + Default> Decoder for ArgumentDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        self.0
            .decode(buf)
            .map_err(|e| Status::invalid_argument(format!("message: does not decode as protobuf: {}", e.message())))
    }

    fn buffer_settings(&self) -> BufferSettings {
        self.0.buffer_settings()
    }
}
