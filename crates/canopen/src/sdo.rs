//! The SDO client: expedited and segmented uploads (reads) and downloads (writes) of one
//! object-dictionary entry at a time, as a state machine fed with the server's frames, and the
//! abort codes of CiA 301 by name. Without allocation: a transfer holds at most
//! [`MAX_TRANSFER`] bytes.

use crate::{CanFrame, cob, valid_node};

/// The longest value one transfer carries (a device name, a mapping table's entry).
pub const MAX_TRANSFER: usize = 256;

/// An SDO abort code, as CiA 301 lists them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AbortCode(pub u32);

impl AbortCode {
    pub const TOGGLE: Self = Self(0x0503_0000);
    pub const TIMED_OUT: Self = Self(0x0504_0000);
    pub const COMMAND: Self = Self(0x0504_0001);
    pub const OUT_OF_MEMORY: Self = Self(0x0504_0005);
    pub const LENGTH_MISMATCH: Self = Self(0x0607_0010);
    pub const GENERAL: Self = Self(0x0800_0000);

    /// What the code means, in the standard's words; `None` for a code it does not list.
    pub fn description(self) -> Option<&'static str> {
        Some(match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write-only object",
            0x0601_0002 => "attempt to write a read-only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => "the objects to be mapped would exceed the PDO's length",
            0x0604_0043 => "general parameter incompatibility",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match: length of service parameter does not match",
            0x0607_0012 => "data type does not match: length of service parameter too high",
            0x0607_0013 => "data type does not match: length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0609_0036 => "maximum value is less than minimum value",
            0x060a_0023 => "resource not available: SDO connection",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => "data cannot be transferred or stored because of local control",
            0x0800_0022 => "data cannot be transferred or stored because of the device state",
            0x0800_0023 => "object dictionary dynamic generation failed, or there is none",
            0x0800_0024 => "no data available",
            _ => return None,
        })
    }
}

impl core::fmt::Display for AbortCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.description() {
            Some(d) => write!(f, "{:#010x} ({d})", self.0),
            None => write!(f, "{:#010x} (not a code CiA 301 lists)", self.0),
        }
    }
}

/// Why a transfer failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SdoError {
    #[error("node {node} aborted the transfer of {index:#06x}:{sub}: {code}")]
    Aborted {
        node: u8,
        index: u16,
        sub: u8,
        code: AbortCode,
    },
    #[error(
        "node {node} answered {index:#06x}:{sub} with command {command:#04x}, not the next step of the transfer"
    )]
    Unexpected {
        node: u8,
        index: u16,
        sub: u8,
        command: u8,
    },
    #[error(
        "node {node} answered for {got_index:#06x}:{got_sub} during the transfer of {index:#06x}:{sub}"
    )]
    OtherObject {
        node: u8,
        index: u16,
        sub: u8,
        got_index: u16,
        got_sub: u8,
    },
    #[error("node {node}'s segment of {index:#06x}:{sub} repeats the last toggle bit")]
    Toggle { node: u8, index: u16, sub: u8 },
    #[error(
        "node {node} sent {len} bytes of {index:#06x}:{sub}, more than the {max} a transfer holds"
    )]
    TooLong {
        node: u8,
        index: u16,
        sub: u8,
        len: usize,
        max: usize,
    },
    #[error("node {node} said {index:#06x}:{sub} has {said} bytes and sent {sent}")]
    Size {
        node: u8,
        index: u16,
        sub: u8,
        said: usize,
        sent: usize,
    },
    #[error("an SDO response of {len} bytes from node {node} (8 expected)")]
    Length { node: u8, len: u8 },
    #[error("a transfer is already under way with node {node}")]
    Busy { node: u8 },
    #[error("no SDO server at node {0}: node ids are 1..=127")]
    Node(u8),
}

/// What the client does after a server frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// Send this frame and wait for the next answer.
    Send(CanFrame),
    /// The transfer is complete; an upload's value is in [`SdoClient::data`].
    Done,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SdoState {
    Idle,
    /// Initiated an upload; waiting for its response.
    UploadInit,
    /// Asked for an upload segment with this toggle.
    UploadSegment {
        toggle: bool,
    },
    DownloadInit,
    /// Sent a download segment with this toggle; `last` when it was the final one.
    DownloadSegment {
        toggle: bool,
        last: bool,
    },
}

/// One node's SDO client channel: one transfer at a time.
#[derive(Clone, Debug)]
pub struct SdoClient {
    node: u8,
    state: SdoState,
    index: u16,
    sub: u8,
    buf: [u8; MAX_TRANSFER],
    len: usize,
    /// Download: bytes sent so far. Upload: the size the server indicated, if it did.
    pos: usize,
    size: Option<usize>,
}

fn request(node: u8, bytes: [u8; 8]) -> CanFrame {
    CanFrame::new(cob::SDO_RX + u16::from(node), &bytes)
}

/// An initiate or abort frame's bytes: command, index, sub-index and four bytes of data (the
/// layout both ends share).
pub(crate) fn multiplexed(command: u8, index: u16, sub: u8, data: [u8; 4]) -> [u8; 8] {
    let [lo, hi] = index.to_le_bytes();
    [command, lo, hi, sub, data[0], data[1], data[2], data[3]]
}

/// An expedited initiate's data bytes: four, less the `n` that carry none where the size is
/// indicated.
pub(crate) fn expedited_len(command: u8) -> usize {
    if command & 0x01 != 0 {
        4 - usize::from((command >> 2) & 0x03)
    } else {
        4
    }
}

/// An expedited initiate's command and data for `value` (one to four bytes, size indicated).
pub(crate) fn expedited(command_class: u8, value: &[u8]) -> (u8, [u8; 4]) {
    let n = value.len().min(4);
    let mut d = [0; 4];
    d[..n].copy_from_slice(&value[..n]);
    (command_class | 0x03 | (((4 - n) as u8) << 2), d)
}

/// A segment's bytes: the toggle, the count of the seven that carry no data, the last flag,
/// then up to seven bytes of `data`.
pub(crate) fn segment(command_class: u8, toggle: bool, data: &[u8], last: bool) -> [u8; 8] {
    let n = data.len().min(7);
    let mut b = [0u8; 8];
    b[0] = command_class | (u8::from(toggle) << 4) | (((7 - n) as u8) << 1) | u8::from(last);
    b[1..1 + n].copy_from_slice(&data[..n]);
    b
}

/// A segment's data bytes.
pub(crate) fn segment_len(command: u8) -> usize {
    7 - usize::from((command >> 1) & 0x07)
}

impl SdoClient {
    pub fn new(node: u8) -> Result<Self, SdoError> {
        if !valid_node(node) {
            return Err(SdoError::Node(node));
        }
        Ok(Self {
            node,
            state: SdoState::Idle,
            index: 0,
            sub: 0,
            buf: [0; MAX_TRANSFER],
            len: 0,
            pos: 0,
            size: None,
        })
    }

    pub fn node(&self) -> u8 {
        self.node
    }

    /// The COB-ID the server answers on.
    pub fn response_id(&self) -> u16 {
        cob::SDO_TX + u16::from(self.node)
    }

    /// Whether a transfer is under way.
    pub fn busy(&self) -> bool {
        self.state != SdoState::Idle
    }

    /// The value the last upload read.
    pub fn data(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    fn begin(&mut self, index: u16, sub: u8) -> Result<(), SdoError> {
        if self.busy() {
            return Err(SdoError::Busy { node: self.node });
        }
        (self.index, self.sub, self.len, self.pos, self.size) = (index, sub, 0, 0, None);
        Ok(())
    }

    /// Starts reading `index:sub`: the frame to send.
    pub fn upload(&mut self, index: u16, sub: u8) -> Result<CanFrame, SdoError> {
        self.begin(index, sub)?;
        self.state = SdoState::UploadInit;
        Ok(request(self.node, multiplexed(0x40, index, sub, [0; 4])))
    }

    /// Starts writing `data` to `index:sub` (expedited up to four bytes, segmented beyond):
    /// the frame to send.
    pub fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<CanFrame, SdoError> {
        if data.len() > MAX_TRANSFER {
            return Err(SdoError::TooLong {
                node: self.node,
                index,
                sub,
                len: data.len(),
                max: MAX_TRANSFER,
            });
        }
        self.begin(index, sub)?;
        self.buf[..data.len()].copy_from_slice(data);
        self.len = data.len();
        self.state = SdoState::DownloadInit;
        if (1..=4).contains(&data.len()) {
            self.pos = data.len();
            let (command, d) = expedited(0x20, data);
            return Ok(request(self.node, multiplexed(command, index, sub, d)));
        }
        let size = (data.len() as u32).to_le_bytes();
        Ok(request(self.node, multiplexed(0x21, index, sub, size)))
    }

    /// Gives up the transfer under way (a timeout): the abort frame to send, if one was.
    pub fn abort(&mut self, code: AbortCode) -> Option<CanFrame> {
        if !self.busy() {
            return None;
        }
        self.state = SdoState::Idle;
        Some(request(
            self.node,
            multiplexed(0x80, self.index, self.sub, code.0.to_le_bytes()),
        ))
    }

    /// Takes a frame from the bus: `Ok(None)` when it is not this client's server answering a
    /// transfer under way. An error ends the transfer.
    pub fn on_frame(&mut self, f: &CanFrame) -> Result<Option<Progress>, SdoError> {
        if f.id != self.response_id() || !self.busy() {
            return Ok(None);
        }
        let result = self.step(f);
        if !matches!(result, Ok(Some(Progress::Send(_)))) {
            self.state = SdoState::Idle;
        }
        result
    }

    fn error_unexpected(&self, command: u8) -> SdoError {
        SdoError::Unexpected {
            node: self.node,
            index: self.index,
            sub: self.sub,
            command,
        }
    }

    fn step(&mut self, f: &CanFrame) -> Result<Option<Progress>, SdoError> {
        let (node, index, sub) = (self.node, self.index, self.sub);
        if f.len != 8 {
            return Err(SdoError::Length { node, len: f.len });
        }
        let d = f.data;
        let command = d[0];
        if command == 0x80 {
            let code = AbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]]));
            return Err(SdoError::Aborted {
                node,
                index,
                sub,
                code,
            });
        }
        let scs = command >> 5;
        match self.state {
            SdoState::Idle => Ok(None),
            SdoState::UploadInit if scs == 2 => {
                self.same_object(&d)?;
                self.upload_initiated(command, &d)
            }
            SdoState::UploadSegment { toggle } if scs == 0 => {
                self.upload_segment(command, &d, toggle)
            }
            SdoState::DownloadInit if scs == 3 => {
                self.same_object(&d)?;
                Ok(Some(self.next_download_segment(false)))
            }
            SdoState::DownloadSegment { toggle, last } if scs == 1 => {
                if (command & 0x10 != 0) != toggle {
                    return Err(SdoError::Toggle { node, index, sub });
                }
                if last {
                    return Ok(Some(Progress::Done));
                }
                Ok(Some(self.next_download_segment(!toggle)))
            }
            _ => Err(self.error_unexpected(command)),
        }
    }

    fn same_object(&self, d: &[u8; 8]) -> Result<(), SdoError> {
        let (got_index, got_sub) = (u16::from_le_bytes([d[1], d[2]]), d[3]);
        if (got_index, got_sub) != (self.index, self.sub) {
            return Err(SdoError::OtherObject {
                node: self.node,
                index: self.index,
                sub: self.sub,
                got_index,
                got_sub,
            });
        }
        Ok(())
    }

    fn upload_initiated(&mut self, command: u8, d: &[u8; 8]) -> Result<Option<Progress>, SdoError> {
        let sized = command & 0x01 != 0;
        if command & 0x02 != 0 {
            let n = expedited_len(command);
            self.buf[..n].copy_from_slice(&d[4..4 + n]);
            self.len = n;
            return Ok(Some(Progress::Done));
        }
        if sized {
            let size = u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize;
            if size > MAX_TRANSFER {
                return Err(SdoError::TooLong {
                    node: self.node,
                    index: self.index,
                    sub: self.sub,
                    len: size,
                    max: MAX_TRANSFER,
                });
            }
            self.size = Some(size);
        }
        self.state = SdoState::UploadSegment { toggle: false };
        Ok(Some(Progress::Send(request(
            self.node,
            [0x60, 0, 0, 0, 0, 0, 0, 0],
        ))))
    }

    fn upload_segment(
        &mut self,
        command: u8,
        d: &[u8; 8],
        toggle: bool,
    ) -> Result<Option<Progress>, SdoError> {
        let (node, index, sub) = (self.node, self.index, self.sub);
        if (command & 0x10 != 0) != toggle {
            return Err(SdoError::Toggle { node, index, sub });
        }
        let n = segment_len(command);
        if self.len + n > MAX_TRANSFER {
            return Err(SdoError::TooLong {
                node,
                index,
                sub,
                len: self.len + n,
                max: MAX_TRANSFER,
            });
        }
        self.buf[self.len..self.len + n].copy_from_slice(&d[1..1 + n]);
        self.len += n;
        if command & 0x01 == 0 {
            self.state = SdoState::UploadSegment { toggle: !toggle };
            let next = 0x60 | (u8::from(!toggle) << 4);
            return Ok(Some(Progress::Send(request(
                node,
                [next, 0, 0, 0, 0, 0, 0, 0],
            ))));
        }
        match self.size {
            Some(said) if said != self.len => Err(SdoError::Size {
                node,
                index,
                sub,
                said,
                sent: self.len,
            }),
            _ => Ok(Some(Progress::Done)),
        }
    }

    /// After an expedited download's confirmation the transfer is done; otherwise the next
    /// segment of up to seven bytes, with `toggle`.
    fn next_download_segment(&mut self, toggle: bool) -> Progress {
        if self.pos >= self.len && self.len <= 4 && self.len > 0 {
            return Progress::Done;
        }
        let n = (self.len - self.pos).min(7);
        let last = self.pos + n >= self.len;
        let bytes = segment(0x00, toggle, &self.buf[self.pos..self.pos + n], last);
        self.pos += n;
        self.state = SdoState::DownloadSegment { toggle, last };
        Progress::Send(request(self.node, bytes))
    }
}

#[cfg(test)]
mod tests {
    // Transfers of every length run against the server, in `sdo_server`'s tests.
    extern crate std;
    use std::string::ToString as _;

    use super::*;

    #[test]
    fn aborts_are_named_and_end_the_transfer() {
        let mut c = SdoClient::new(3).unwrap();
        c.upload(0x1000, 0).unwrap();
        let abort = CanFrame::new(0x583, &[0x80, 0x00, 0x10, 0, 0x00, 0x00, 0x02, 0x06]);
        let e = c.on_frame(&abort).unwrap_err();
        assert_eq!(
            e,
            SdoError::Aborted {
                node: 3,
                index: 0x1000,
                sub: 0,
                code: AbortCode(0x0602_0000)
            }
        );
        assert!(e.to_string().contains("object does not exist"));
        assert!(!c.busy());
        assert_eq!(c.on_frame(&abort), Ok(None), "nothing under way: ignored");
    }

    #[test]
    fn wrong_answers_are_errors_not_progress() {
        let mut c = SdoClient::new(3).unwrap();
        c.upload(0x1008, 0).unwrap();
        // A download confirmation to an upload.
        let e = c
            .on_frame(&CanFrame::new(0x583, &[0x60, 0x08, 0x10, 0, 0, 0, 0, 0]))
            .unwrap_err();
        assert!(matches!(e, SdoError::Unexpected { command: 0x60, .. }));
        c.upload(0x1008, 0).unwrap();
        let e = c
            .on_frame(&CanFrame::new(0x583, &[0x43, 0x09, 0x10, 0, 1, 2, 3, 4]))
            .unwrap_err();
        assert!(matches!(
            e,
            SdoError::OtherObject {
                got_index: 0x1009,
                ..
            }
        ));
        c.upload(0x1008, 0).unwrap();
        let e = c
            .on_frame(&CanFrame::new(0x583, &[0x43, 0x08]))
            .unwrap_err();
        assert_eq!(e, SdoError::Length { node: 3, len: 2 });
        // A segment that repeats the toggle.
        c.upload(0x1008, 0).unwrap();
        let ask = c
            .on_frame(&CanFrame::new(0x583, &[0x41, 0x08, 0x10, 0, 20, 0, 0, 0]))
            .unwrap();
        assert!(matches!(ask, Some(Progress::Send(_))));
        let e = c
            .on_frame(&CanFrame::new(0x583, &[0x10, 1, 2, 3, 4, 5, 6, 7]))
            .unwrap_err();
        assert!(matches!(e, SdoError::Toggle { .. }));
        // A size said and another sent.
        c.upload(0x1008, 0).unwrap();
        c.on_frame(&CanFrame::new(0x583, &[0x41, 0x08, 0x10, 0, 20, 0, 0, 0]))
            .unwrap();
        let e = c
            .on_frame(&CanFrame::new(0x583, &[0x01, 1, 2, 3, 4, 5, 6, 7]))
            .unwrap_err();
        assert!(matches!(
            e,
            SdoError::Size {
                said: 20,
                sent: 7,
                ..
            }
        ));
        // Too long to hold.
        c.upload(0x1008, 0).unwrap();
        let e = c
            .on_frame(&CanFrame::new(0x583, &[0x41, 0x08, 0x10, 0, 0, 2, 0, 0]))
            .unwrap_err();
        assert!(matches!(e, SdoError::TooLong { len: 512, .. }));
        assert!(SdoClient::new(0).is_err() && SdoClient::new(128).is_err());
        c.upload(0x1008, 0).unwrap();
        assert!(matches!(c.upload(0x1009, 0), Err(SdoError::Busy { .. })));
        let abort = c.abort(AbortCode::TIMED_OUT).unwrap();
        assert_eq!(abort.payload(), &[0x80, 0x08, 0x10, 0, 0, 0, 0x04, 0x05]);
    }
}
