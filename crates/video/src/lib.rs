//! Site video: H.264 encoding and decoding of their frames (`codec`,
//! OpenH264 built from source), the frames as RTP with the standard H.264 payload format
//! (RFC 6184) and each frame's capture time in the abs-capture-time header extension
//! (`stream`), and the SDP that describes a stream to standard tools and describes a real
//! camera's stream to vcr (`sdp`), what the operator side holds of each camera (`board`), and
//! the transport-wide numbers and arrival feedback that rate control reads (`transport_cc`),
//! the stream's protection with SRTP, its key stated in the SDP (`srtp`), each frame's
//! repair packets against loss (`fec`), and lost packets asked for and sent again where a
//! round trip fits (`rtx`).
//! The cameras themselves are geometry, in `optics`. No sockets: the caller sends and
//! receives the datagrams.

pub mod board;
pub mod codec;
pub mod fec;
pub mod reference;
pub mod rtx;
pub mod sdp;
pub mod srtp;
pub mod stream;
pub mod transport_cc;

/// Why a frame, a packet or a description was refused.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("the H.264 codec: {0}")]
    Codec(String),
    #[error("a frame of {got} bytes is not {width}×{height} RGB ({want} bytes)")]
    FrameSize {
        got: usize,
        want: usize,
        width: u32,
        height: u32,
    },
    #[error("an RTP packet: {0}")]
    Packet(String),
    #[error("SRTP: {0}")]
    Srtp(String),
    #[error("the SDP, line {line}: {why}")]
    Sdp { line: usize, why: String },
}
