//! Linux UIO: devices found by name in sysfs, register maps through mmap, the interrupt
//! through 4-byte read/write on the device node (`Documentation/driver-api/uio-howto.rst`).

use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::os::unix::fs::FileTypeExt;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use memmap2::{MmapOptions, MmapRaw};
use nix::errno::Errno;
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
use nix::unistd::{sysconf, SysconfVar};

use super::sysfs::{read_attribute, read_hex};
use super::LinuxBackendError;
use crate::backend::{Interrupt, RegisterBlock};

/// The system page size: UIO selects map M by the mmap offset M × page size.
pub fn page_size() -> usize {
    match sysconf(SysconfVar::PAGE_SIZE) {
        Ok(Some(size)) if size > 0 => size as usize,
        // POSIX requires _SC_PAGESIZE; Linux always answers it.
        other => panic!("sysconf(_SC_PAGESIZE) answered {other:?}"),
    }
}

/// One `uioN` entry of the UIO class directory, for error messages.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UioListing {
    /// N of `uioN`.
    pub index: u32,
    /// The directory entry, `uioN`.
    pub entry: String,
    /// Its `name` attribute; `None` when unreadable.
    pub name: Option<String>,
}

impl std::fmt::Display for UioListing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.name {
            Some(name) => write!(f, "{} '{name}'", self.entry),
            None => write!(f, "{} (name unreadable)", self.entry),
        }
    }
}

/// One memory map of a UIO device (`maps/mapM`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UioMap {
    pub index: usize,
    /// Bytes, from `maps/mapM/size`.
    pub size: usize,
    /// Physical address from `maps/mapM/addr`, when the attribute exists.
    pub phys_addr: Option<u64>,
}

/// A UIO device found by name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UioDevice {
    /// N of `uioN`.
    pub index: u32,
    pub name: String,
    /// `<sysfs_uio_root>/uioN`.
    pub sysfs_dir: PathBuf,
    /// `<dev_root>/uioN`.
    pub node: PathBuf,
    /// The maps in index order.
    pub maps: Vec<UioMap>,
}

/// The `uioN` entries under `sysfs_root`, sorted by N, with their names.
pub fn list_uio_devices(sysfs_root: &Path) -> Result<Vec<UioListing>, LinuxBackendError> {
    let entries = std::fs::read_dir(sysfs_root).map_err(|source| {
        LinuxBackendError::io("list the UIO class directory (is a UIO driver loaded?)", sysfs_root, source)
    })?;
    let mut listings: Vec<UioListing> = Vec::new();
    for entry in entries {
        let entry =
            entry.map_err(|source| LinuxBackendError::io("list the UIO class directory", sysfs_root, source))?;
        let file_name = entry.file_name().to_string_lossy().into_owned();
        let Some(index) = uio_index(&file_name) else { continue };
        let name = read_attribute(&entry.path().join("name")).ok();
        listings.push(UioListing { index, entry: file_name, name });
    }
    listings.sort_by_key(|listing| listing.index);
    Ok(listings)
}

fn uio_index(entry: &str) -> Option<u32> {
    let digits = entry.strip_prefix("uio")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Finds the UIO device whose `name` is `name` and reads its maps. Its node is
/// `<dev_root>/uioN`.
pub fn find_uio_device(sysfs_root: &Path, dev_root: &Path, name: &str) -> Result<UioDevice, LinuxBackendError> {
    let listings = list_uio_devices(sysfs_root)?;
    let matches: Vec<&UioListing> = listings.iter().filter(|l| l.name.as_deref() == Some(name)).collect();
    let listing = match matches.as_slice() {
        [one] => *one,
        [] => {
            return Err(LinuxBackendError::UioNotFound {
                name: name.to_string(),
                root: sysfs_root.to_path_buf(),
                found: listings.clone(),
            })
        }
        several => {
            return Err(LinuxBackendError::UioAmbiguous {
                name: name.to_string(),
                root: sysfs_root.to_path_buf(),
                matches: several.iter().map(|l| l.entry.clone()).collect(),
            })
        }
    };
    let index = listing.index;
    let sysfs_dir = sysfs_root.join(&listing.entry);
    let maps = read_maps(&sysfs_dir.join("maps"))?;
    Ok(UioDevice { index, name: name.to_string(), sysfs_dir, node: dev_root.join(&listing.entry), maps })
}

/// `maps/mapM/{size,addr}`; a device without memory has no `maps` directory.
fn read_maps(maps_dir: &Path) -> Result<Vec<UioMap>, LinuxBackendError> {
    let entries = match std::fs::read_dir(maps_dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(LinuxBackendError::io("list", maps_dir, source)),
    };
    let mut maps = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| LinuxBackendError::io("list", maps_dir, source))?;
        let file_name = entry.file_name().to_string_lossy().into_owned();
        let Some(index) = file_name.strip_prefix("map").and_then(|digits| digits.parse::<usize>().ok()) else {
            continue;
        };
        let size_path = entry.path().join("size");
        let size = read_hex(&size_path)?;
        let size = usize::try_from(size).map_err(|_| LinuxBackendError::Parse {
            path: size_path,
            expected: "a map size that fits this machine's address space",
            found: format!("{size:#x}"),
        })?;
        let addr_path = entry.path().join("addr");
        let phys_addr = if addr_path.exists() { Some(read_hex(&addr_path)?) } else { None };
        maps.push(UioMap { index, size, phys_addr });
    }
    maps.sort_by_key(|map| map.index);
    Ok(maps)
}

impl UioDevice {
    /// Maps map `map` (at offset `map` × page size of the node) and checks it holds at least
    /// `needed` bytes.
    /// Map `map` as sysfs describes it, checked to hold at least `needed` bytes.
    pub fn checked_map(&self, map: usize, needed: usize) -> Result<&UioMap, LinuxBackendError> {
        let Some(info) = self.maps.iter().find(|m| m.index == map) else {
            return Err(LinuxBackendError::NoSuchMap {
                name: self.name.clone(),
                node: self.node.clone(),
                sysfs_dir: self.sysfs_dir.clone(),
                map,
                available: self.maps.len(),
            });
        };
        if info.size < needed {
            return Err(LinuxBackendError::MapTooSmall { name: self.name.clone(), map, size: info.size, needed });
        }
        Ok(info)
    }

    pub fn map_registers(&self, map: usize, needed: usize) -> Result<UioRegisters, LinuxBackendError> {
        let info = self.checked_map(map, needed)?;
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(&self.node)
            .map_err(|source| LinuxBackendError::io("open the UIO device node", &self.node, source))?;
        let metadata =
            file.metadata().map_err(|source| LinuxBackendError::io("stat the UIO device node", &self.node, source))?;
        let offset = (map * page_size()) as u64;
        if metadata.file_type().is_file() && metadata.len() < offset + info.size as u64 {
            return Err(LinuxBackendError::EmulationFileTooShort {
                path: self.node.clone(),
                len: metadata.len(),
                needed: offset + info.size as u64,
            });
        }
        let mapping = MmapOptions::new()
            .offset(offset)
            .len(info.size)
            .map_raw(&file)
            .map_err(|source| LinuxBackendError::io("mmap the UIO map of", &self.node, source))?;
        Ok(UioRegisters { mapping, len: info.size, label: format!("{} map {map}", self.name) })
    }

    /// Opens the device node as the interrupt channel.
    pub fn open_interrupt(&self) -> Result<UioInterrupt, LinuxBackendError> {
        UioInterrupt::open(&self.node)
    }
}

/// A mapped UIO register block.
///
/// Offsets come from the register-map constants, so an offset outside the map or not 4-byte
/// aligned is a bug in the driver: [`RegisterBlock::read32`] and [`RegisterBlock::write32`]
/// panic with the offset and the map's size rather than touch memory outside the map.
pub struct UioRegisters {
    mapping: MmapRaw,
    len: usize,
    label: String,
}

impl UioRegisters {
    /// Bytes mapped.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// `<UIO name> map <M>`, for messages.
    pub fn label(&self) -> &str {
        &self.label
    }

    fn register(&self, offset: usize) -> *mut u32 {
        let in_map = offset.checked_add(4).is_some_and(|end| end <= self.len);
        assert!(
            in_map && offset.is_multiple_of(4),
            "{}: register offset {offset:#x} is outside the {:#x}-byte map or not 4-byte aligned (a driver bug)",
            self.label,
            self.len
        );
        self.mapping.as_mut_ptr().wrapping_add(offset).cast::<u32>()
    }
}

impl RegisterBlock for UioRegisters {
    fn read32(&self, offset: usize) -> u32 {
        let register = self.register(offset);
        // SAFETY: `register` checked that the word lies inside the live mapping and is 4-byte
        // aligned (the mapping is page aligned). Device memory changes under us, hence the
        // volatile access: the compiler must neither elide nor merge it.
        u32::from_le(unsafe { std::ptr::read_volatile(register) })
    }

    fn write32(&self, offset: usize, value: u32) {
        let register = self.register(offset);
        // SAFETY: as in `read32`; a register write is a side effect the compiler must keep.
        unsafe { std::ptr::write_volatile(register, value.to_le()) }
    }
}

/// The UIO interrupt channel: a UIO device node, or a Unix-domain stream socket with the same
/// protocol (a 4-byte read returns the native-endian running count, a 4-byte write of 1 or 0
/// unmasks or masks the line), as an emulated board offers it.
pub struct UioInterrupt {
    channel: File,
    path: PathBuf,
    last_count: Option<u32>,
    /// The board's lock: an exclusive `flock` on the device node, held while this is open.
    _board_lock: Option<nix::fcntl::Flock<File>>,
}

impl UioInterrupt {
    /// Opens `path`: connects when it is a socket, else opens it read-write.
    pub fn open(path: &Path) -> Result<UioInterrupt, LinuxBackendError> {
        let metadata =
            std::fs::metadata(path).map_err(|source| LinuxBackendError::io("open the interrupt node", path, source))?;
        let channel = if metadata.file_type().is_socket() {
            let stream = UnixStream::connect(path)
                .map_err(|source| LinuxBackendError::io("connect to the interrupt socket", path, source))?;
            File::from(OwnedFd::from(stream))
        } else if metadata.file_type().is_fifo() {
            // Opened read-write, a FIFO hands our own enable words back as interrupt counts.
            return Err(LinuxBackendError::WrongNodeKind {
                path: path.to_path_buf(),
                what: "an interrupt channel must be a UIO device node or a Unix-domain stream socket, \
                       this is a FIFO"
                    .to_string(),
            });
        } else if metadata.file_type().is_file() || metadata.is_dir() {
            // A regular file is always readable and never blocks: waits would spin on EOF.
            return Err(LinuxBackendError::WrongNodeKind {
                path: path.to_path_buf(),
                what: "an interrupt channel must be a UIO device node or a Unix-domain stream socket, \
                       this is a regular file or directory"
                    .to_string(),
            });
        } else {
            OpenOptions::new()
                .read(true)
                .write(true)
                .open(path)
                .map_err(|source| LinuxBackendError::io("open the interrupt node", path, source))?
        };
        // One program drives the board at a time: a second one (a bring-up or a calibration
        // beside the running daemon, a daemon of another prefix) would reconfigure it under the
        // first. The lock goes with the last descriptor of this open, however the program ends.
        // An emulated board's socket is its emulator's to share out.
        let board_lock = match metadata.file_type().is_socket() {
            true => None,
            false => {
                let shared = channel
                    .try_clone()
                    .map_err(|source| LinuxBackendError::io("duplicate the interrupt node", path, source))?;
                match nix::fcntl::Flock::lock(shared, nix::fcntl::FlockArg::LockExclusiveNonblock) {
                    Ok(lock) => Some(lock),
                    Err((_, Errno::EWOULDBLOCK)) => {
                        return Err(LinuxBackendError::BoardInUse { path: path.to_path_buf() })
                    }
                    Err((_, errno)) => {
                        return Err(LinuxBackendError::io("lock the interrupt node", path, errno.into()))
                    }
                }
            }
        };
        Ok(UioInterrupt { channel, path: path.to_path_buf(), last_count: None, _board_lock: board_lock })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The running count returned by the last completed wait; `None` before the first.
    pub fn last_count(&self) -> Option<u32> {
        self.last_count
    }

    fn context(&self, error: io::Error) -> io::Error {
        io::Error::new(error.kind(), format!("{}: {error}", self.path.display()))
    }

    /// Polls for readability until `deadline`, retrying on signals.
    fn poll_readable(&self, deadline: Instant) -> io::Result<Option<PollFlags>> {
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            let mut fds = [PollFd::new(self.channel.as_fd(), PollFlags::POLLIN)];
            match poll(&mut fds, poll_timeout(remaining)) {
                Ok(0) => return Ok(None),
                Ok(_) => return Ok(Some(fds[0].revents().unwrap_or(PollFlags::empty()))),
                Err(Errno::EINTR) => continue,
                Err(errno) => return Err(io::Error::from(errno)),
            }
        }
    }
}

/// poll(2) counts whole milliseconds: round up, so that a short timeout still waits.
fn poll_timeout(remaining: Duration) -> PollTimeout {
    let millis = remaining.as_nanos().div_ceil(1_000_000);
    i32::try_from(millis).ok().and_then(|ms| PollTimeout::try_from(ms).ok()).unwrap_or(PollTimeout::MAX)
}

impl Interrupt for UioInterrupt {
    fn set_enabled(&mut self, enabled: bool) -> io::Result<()> {
        let word = u32::from(enabled).to_ne_bytes();
        self.channel.write_all(&word).map_err(|e| self.context(e))
    }

    fn wait(&mut self, timeout: Duration) -> io::Result<Option<u32>> {
        let deadline = Instant::now() + timeout;
        let Some(revents) = self.poll_readable(deadline).map_err(|e| self.context(e))? else {
            return Ok(None);
        };
        if revents.intersects(PollFlags::POLLERR | PollFlags::POLLNVAL) && !revents.contains(PollFlags::POLLIN) {
            return Err(self.context(io::Error::other(format!("poll reports {revents:?}"))));
        }
        let mut word = [0u8; 4];
        if let Err(e) = self.channel.read_exact(&mut word) {
            let e = if e.kind() == io::ErrorKind::UnexpectedEof {
                io::Error::new(io::ErrorKind::UnexpectedEof, "interrupt channel closed by the other end")
            } else {
                e
            };
            return Err(self.context(e));
        }
        let count = u32::from_ne_bytes(word);
        self.last_count = Some(count);
        Ok(Some(count))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uio_entries_are_uio_and_digits() {
        assert_eq!(uio_index("uio0"), Some(0));
        assert_eq!(uio_index("uio12"), Some(12));
        assert_eq!(uio_index("uio"), None);
        assert_eq!(uio_index("uio1a"), None);
        assert_eq!(uio_index("gpio1"), None);
    }

    #[test]
    fn poll_timeouts_round_up_to_whole_milliseconds() {
        assert_eq!(i32::from(poll_timeout(Duration::ZERO)), 0);
        assert_eq!(i32::from(poll_timeout(Duration::from_micros(1))), 1);
        assert_eq!(i32::from(poll_timeout(Duration::from_micros(1500))), 2);
        assert_eq!(i32::from(poll_timeout(Duration::from_millis(250))), 250);
        assert_eq!(i32::from(poll_timeout(Duration::from_secs(u64::MAX))), i32::MAX);
    }
}
