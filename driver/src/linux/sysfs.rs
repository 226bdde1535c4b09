//! Reading and writing sysfs attributes, with errors that name the attribute's path.

use std::fs::{File, OpenOptions};
use std::io::{self, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::LinuxBackendError;

/// The attribute's text without the trailing newline the kernel appends.
pub(crate) fn read_attribute(path: &Path) -> Result<String, LinuxBackendError> {
    std::fs::read_to_string(path)
        .map(|text| text.trim().to_string())
        .map_err(|source| LinuxBackendError::io("read", path, source))
}

/// An attribute the kernel prints as `0x`-prefixed hexadecimal (UIO map sizes and addresses,
/// u-dma-buf's `phys_addr`).
pub(crate) fn read_hex(path: &Path) -> Result<u64, LinuxBackendError> {
    let text = read_attribute(path)?;
    parse_hex(&text).ok_or_else(|| LinuxBackendError::Parse {
        path: path.to_path_buf(),
        expected: "a hexadecimal number with a 0x prefix (e.g. 0x00004000)",
        found: text,
    })
}

/// An attribute the kernel prints in decimal (u-dma-buf's `size`, `dma_coherent`).
pub(crate) fn read_decimal(path: &Path) -> Result<u64, LinuxBackendError> {
    let text = read_attribute(path)?;
    text.parse::<u64>().map_err(|_| LinuxBackendError::Parse {
        path: path.to_path_buf(),
        expected: "a decimal number",
        found: text,
    })
}

fn parse_hex(text: &str) -> Option<u64> {
    let digits = text.strip_prefix("0x").or_else(|| text.strip_prefix("0X"))?;
    if digits.is_empty() {
        return None;
    }
    u64::from_str_radix(digits, 16).ok()
}

/// An attribute opened once for writing, for the life of its owner: writes on the frame path
/// then need no new file descriptor, so a process out of descriptors (EMFILE) still syncs its
/// buffers.
///
/// Each write is one write(2), as `echo value > path` does: sysfs hands it to the driver's
/// store function whatever the file offset. A regular file on another file system standing in
/// for the attribute (emulated trees in tests, `hwsim serve`) is rewound and truncated first,
/// so that it holds exactly the last value. Never creates the file: a missing attribute is a
/// wrong path or an old driver, and must fail.
pub(crate) struct AttributeWriter {
    path: PathBuf,
    file: File,
    emulated: bool,
}

impl AttributeWriter {
    pub(crate) fn open(path: &Path) -> Result<AttributeWriter, LinuxBackendError> {
        let file = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(|source| LinuxBackendError::io("open for writing", path, source))?;
        let regular = file.metadata().map_err(|source| LinuxBackendError::io("stat", path, source))?.is_file();
        let on_sysfs = nix::sys::statfs::fstatfs(&file)
            .map(|fs| fs.filesystem_type() == nix::sys::statfs::SYSFS_MAGIC)
            .map_err(|errno| LinuxBackendError::io("statfs", path, io::Error::from(errno)))?;
        Ok(AttributeWriter { path: path.to_path_buf(), file, emulated: regular && !on_sysfs })
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    pub(crate) fn write(&mut self, value: &str) -> io::Result<()> {
        if self.emulated {
            self.file.set_len(0)?;
            self.file.seek(SeekFrom::Start(0))?;
        }
        let written = self.file.write(value.as_bytes())?;
        if written != value.len() {
            return Err(io::Error::new(
                io::ErrorKind::WriteZero,
                format!("{} took {written} of the {} bytes of {value:?}", self.path.display(), value.len()),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::parse_hex;

    #[test]
    fn hex_attributes_need_the_prefix_and_digits() {
        assert_eq!(parse_hex("0x00004000"), Some(0x4000));
        assert_eq!(parse_hex("0X1F000000"), Some(0x1F00_0000));
        assert_eq!(parse_hex("0x000000087e000000"), Some(0x8_7E00_0000));
        assert_eq!(parse_hex("4000"), None);
        assert_eq!(parse_hex("0x"), None);
        assert_eq!(parse_hex("0xg"), None);
    }
}
