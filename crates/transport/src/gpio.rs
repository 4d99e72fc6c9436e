//! One output line through the Linux GPIO character device (`/dev/gpiochipN`, uAPI v2): the
//! machine's hardware enable. Requested inactive, so the line is down until asked up, and
//! released (down, by the kernel) when the process ends however it ends.

use std::path::Path;

use gpiocdev::Request;
use gpiocdev::line::Value;

/// Why the line could not be opened or set.
#[derive(Debug, thiserror::Error)]
#[error("GPIO line {offset} of {chip}: {source}")]
pub struct GpioError {
    pub chip: String,
    pub offset: u32,
    #[source]
    pub source: gpiocdev::Error,
}

/// An output line held by this process.
#[derive(Debug)]
pub struct GpioOutput {
    request: Request,
    chip: String,
    offset: u32,
}

impl GpioOutput {
    /// Requests line `offset` of `chip` as an output, inactive.
    pub fn open(chip: &Path, offset: u32) -> Result<Self, GpioError> {
        let err = |source| GpioError {
            chip: chip.display().to_string(),
            offset,
            source,
        };
        let request = Request::builder()
            .on_chip(chip)
            .with_consumer("vcr enable")
            .with_line(offset)
            .as_output(Value::Inactive)
            .request()
            .map_err(err)?;
        Ok(Self {
            request,
            chip: chip.display().to_string(),
            offset,
        })
    }

    /// Drives the line active (`true`) or inactive.
    pub fn set(&mut self, active: bool) -> Result<(), GpioError> {
        let value = if active {
            Value::Active
        } else {
            Value::Inactive
        };
        self.request
            .set_value(self.offset, value)
            .map(|_| ())
            .map_err(|source| GpioError {
                chip: self.chip.clone(),
                offset: self.offset,
                source,
            })
    }
}
