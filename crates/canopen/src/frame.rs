//! A classic CAN data frame with an 11-bit identifier: what every CANopen message travels in.

/// A classic CAN data frame with an 11-bit identifier.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CanFrame {
    pub id: u16,
    pub len: u8,
    pub data: [u8; 8],
}

impl CanFrame {
    /// A frame of `id` (masked to 11 bits) carrying the first eight bytes of `data` at most.
    pub fn new(id: u16, data: &[u8]) -> Self {
        let mut d = [0; 8];
        let n = data.len().min(8);
        d[..n].copy_from_slice(&data[..n]);
        Self {
            id: id & 0x7ff,
            len: n as u8,
            data: d,
        }
    }

    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}
