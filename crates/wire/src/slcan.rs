//! slcan (Lawicel) — the ASCII serial protocol of common USB–CAN adapters: `tIIILDD…\r` for
//! an 11-bit frame, `S0`–`S8` to set the bitrate, `O` to open, `C` to close, `\r` to
//! acknowledge and BEL to refuse. Both ends are here: the host's and the adapter's.

use crate::can::CanFrame;

/// Longest line: `T` + 8 id + 1 len + 16 data + `\r`.
pub const MAX_LINE: usize = 27;

/// What a line says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Event {
    Frame(CanFrame),
    /// `S0`..`S8`: 10 k, 20 k, 50 k, 100 k, 125 k, 250 k, 500 k, 800 k, 1 M bit/s.
    SetBitrate(u8),
    Open,
    Close,
    /// An empty line: the adapter's OK.
    Ack,
    /// BEL: the adapter refused the last command.
    Nack,
}

/// Counts of the decoder.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, schemars::JsonSchema))]
pub struct SlcanStats {
    pub lines: u64,
    pub frames: u64,
    pub bad_lines: u64,
    pub overflows: u64,
    /// Extended-id and remote frames: valid slcan, but not used by this protocol.
    pub ignored: u64,
}

/// Writes a frame as an slcan line into `out`; returns its length.
pub fn encode_frame(f: &CanFrame, out: &mut [u8; MAX_LINE]) -> usize {
    const HEX: &[u8; 16] = b"0123456789ABCDEF";
    let mut n = 0;
    let mut put = |b: u8| {
        out[n] = b;
        n += 1;
    };
    put(b't');
    for shift in [8, 4, 0] {
        put(HEX[usize::from((f.id >> shift) & 0xf)]);
    }
    put(b'0' + f.len.min(8));
    for b in f.payload() {
        put(HEX[usize::from(b >> 4)]);
        put(HEX[usize::from(b & 0xf)]);
    }
    put(b'\r');
    n
}

fn hex(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

fn parse(line: &[u8]) -> Option<Event> {
    match line.first()? {
        b't' => {
            if line.len() < 5 {
                return None;
            }
            let id = line[1..4]
                .iter()
                .try_fold(0u16, |acc, &b| Some(acc << 4 | u16::from(hex(b)?)))?;
            let len = hex(line[4]).filter(|&l| l <= 8)?;
            let data_hex = &line[5..];
            if data_hex.len() != 2 * usize::from(len) || id > 0x7ff {
                return None;
            }
            let mut data = [0u8; 8];
            for (k, pair) in data_hex.chunks_exact(2).enumerate() {
                data[k] = hex(pair[0])? << 4 | hex(pair[1])?;
            }
            Some(Event::Frame(CanFrame { id, len, data }))
        }
        b'S' if line.len() == 2 => hex(line[1]).filter(|&r| r <= 8).map(Event::SetBitrate),
        b'O' if line.len() == 1 => Some(Event::Open),
        b'C' if line.len() == 1 => Some(Event::Close),
        _ => None,
    }
}

/// Streaming slcan decoder with a fixed line buffer.
#[derive(Debug, Default)]
pub struct SlcanDecoder {
    line: [u8; MAX_LINE],
    len: usize,
    overflowed: bool,
    stats: SlcanStats,
}

impl SlcanDecoder {
    pub fn stats(&self) -> SlcanStats {
        self.stats
    }

    /// Feeds one byte; returns an event when it ends a meaningful line.
    pub fn push(&mut self, byte: u8) -> Option<Event> {
        match byte {
            0x07 => {
                self.len = 0;
                Some(Event::Nack)
            }
            b'\r' | b'\n' => {
                let len = core::mem::take(&mut self.len);
                if core::mem::take(&mut self.overflowed) {
                    self.stats.overflows += 1;
                    return None;
                }
                if byte == b'\n' && len == 0 {
                    return None;
                }
                self.stats.lines += 1;
                if len == 0 {
                    return Some(Event::Ack);
                }
                let line = &self.line[..len];
                if matches!(line[0], b'T' | b'r' | b'R') {
                    self.stats.ignored += 1;
                    return None;
                }
                match parse(line) {
                    Some(e) => {
                        if matches!(e, Event::Frame(_)) {
                            self.stats.frames += 1;
                        }
                        Some(e)
                    }
                    None => {
                        self.stats.bad_lines += 1;
                        None
                    }
                }
            }
            _ => {
                if self.len < MAX_LINE {
                    self.line[self.len] = byte;
                    self.len += 1;
                } else {
                    self.overflowed = true;
                }
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn frames_and_commands_parse() {
        let mut d = SlcanDecoder::default();
        let mut events = Vec::new();
        for &b in b"S6\rO\rt1A13112233\r\rjunk\r\x07" {
            events.extend(d.push(b));
        }
        assert_eq!(
            events,
            [
                Event::SetBitrate(6),
                Event::Open,
                Event::Frame(CanFrame::new(0x1a1, &[0x11, 0x22, 0x33])),
                Event::Ack,
                Event::Nack
            ]
        );
        assert_eq!(d.stats().bad_lines, 1);
    }

    proptest! {
        #[test]
        fn frames_round_trip(id in 0u16..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = CanFrame::new(id, &data);
            let mut line = [0u8; MAX_LINE];
            let n = encode_frame(&f, &mut line);
            let mut d = SlcanDecoder::default();
            let got: Vec<_> = line[..n].iter().filter_map(|&b| d.push(b)).collect();
            prop_assert_eq!(got, vec![Event::Frame(f)]);
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
            let mut d = SlcanDecoder::default();
            for b in bytes {
                let _ = d.push(b);
            }
        }
    }
}
