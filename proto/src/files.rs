//! Reading the files the contracts are written in (configurations, scenes, calibration tables),
//! bounded: a path that names `/dev/zero`, a FIFO or a runaway file fails with an error that says
//! so, instead of reading until memory runs out.

use std::io::{self, Read};
use std::path::Path;

/// The largest configuration or scene text read, bytes (the documented example is 15 kB).
pub const MAX_TEXT_BYTES: u64 = 4 << 20;

/// Reads at most `limit` bytes of `path`; a longer file is an error that names the limit.
pub fn read_bounded(path: &Path, limit: u64) -> io::Result<Vec<u8>> {
    let file = std::fs::File::open(path)?;
    let mut bytes = Vec::new();
    file.take(limit + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("longer than {limit} bytes, the most read of such a file (is it the right file?)"),
        ));
    }
    Ok(bytes)
}

/// [`read_bounded`] of a UTF-8 text of at most [`MAX_TEXT_BYTES`].
pub fn read_text(path: &Path) -> io::Result<String> {
    String::from_utf8(read_bounded(path, MAX_TEXT_BYTES)?)
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, format!("not UTF-8 text: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_endless_file_is_refused_after_the_limit() {
        let e = read_bounded(Path::new("/dev/zero"), 1000).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidData);
        assert!(e.to_string().contains("longer than 1000 bytes"), "{e}");
        let e = read_text(Path::new("/dev/zero")).unwrap_err();
        assert!(e.to_string().contains(&format!("longer than {MAX_TEXT_BYTES} bytes")), "{e}");
    }

    #[test]
    fn a_file_within_the_limit_is_read_whole() {
        let path = std::env::temp_dir().join(format!("rascene-files-{}", std::process::id()));
        std::fs::write(&path, "a = 1\n").unwrap();
        assert_eq!(read_text(&path).unwrap(), "a = 1\n");
        assert_eq!(read_bounded(&path, 6).unwrap().len(), 6);
        assert!(read_bounded(&path, 5).is_err());
        std::fs::remove_file(&path).unwrap();
    }
}
