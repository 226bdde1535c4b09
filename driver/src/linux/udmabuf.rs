//! u-dma-buf (ikwzm/udmabuf): physically contiguous DMA buffers as `/dev/<name>`, with the
//! CPU cache left on and synced explicitly through the sysfs attributes of
//! `/sys/class/u-dma-buf/<name>/` (older releases: `/sys/class/udmabuf/<name>/`).

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use memmap2::{MmapMut, MmapOptions};

use super::sysfs::{read_decimal, read_hex, AttributeWriter};
use super::LinuxBackendError;
use crate::backend::DmaBuffer;

/// The `sync_direction` of a buffer: which way its DMA goes, hence what a sync does to the
/// cache (values of the kernel's `enum dma_data_direction`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DmaDirection {
    /// Both ways: every sync cleans and invalidates.
    Bidirectional = 0,
    /// The device reads (the Tx burst): sync for device cleans the CPU's writes to memory.
    ToDevice = 1,
    /// The device writes (Rx bursts): sync for device cleans dirty lines so none is evicted
    /// over the device's data later; sync for CPU invalidates so the CPU reads what the device
    /// wrote.
    FromDevice = 2,
}

/// The attribute files of one sync, opened at open (a missing one is a configuration error at
/// start, not a failed frame) and kept open (a sync needs no new file descriptor).
struct SyncAttributes {
    offset: AttributeWriter,
    size: AttributeWriter,
    direction: AttributeWriter,
    for_cpu: AttributeWriter,
    for_device: AttributeWriter,
}

impl SyncAttributes {
    fn open(class_dir: &Path) -> Result<SyncAttributes, LinuxBackendError> {
        let open = |name: &str| {
            let path = class_dir.join(name);
            if !path.exists() {
                return Err(LinuxBackendError::io(
                    "find the cache-sync attribute",
                    &path,
                    io::Error::new(io::ErrorKind::NotFound, "u-dma-buf without manual cache sync support"),
                ));
            }
            AttributeWriter::open(&path)
        };
        Ok(SyncAttributes {
            offset: open("sync_offset")?,
            size: open("sync_size")?,
            direction: open("sync_direction")?,
            for_cpu: open("sync_for_cpu")?,
            for_device: open("sync_for_device")?,
        })
    }
}

/// A mapped u-dma-buf.
///
/// Cache maintenance: [`DmaBuffer::sync_for_cpu`] and [`DmaBuffer::sync_for_device`] write
/// `sync_offset`, `sync_size` and `sync_direction` (decimal), then `1` to the trigger
/// attribute, which makes u-dma-buf call `dma_sync_single_for_{cpu,device}` on that span.
/// The separate attributes (rather than the combined `0x<offset><size|dir|1>` command newer
/// releases accept) work with every release and with spans that are not multiples of 16 bytes.
/// When `dma_coherent` reads 1 the hardware keeps the cache coherent and syncs only check the
/// span. The node is never opened with O_SYNC: an uncached mapping is about 5x slower for the
/// CPU's sample processing.
pub struct UdmaBuffer {
    name: String,
    class_dir: PathBuf,
    node: PathBuf,
    phys_addr: u64,
    size: usize,
    direction: DmaDirection,
    sync: Option<SyncAttributes>,
    cache_syncs: u64,
    mapping: MmapMut,
}

impl UdmaBuffer {
    /// Opens the u-dma-buf `name`: its attributes in the first of `sysfs_roots` that has a
    /// `<name>` directory, its node `<dev_root>/<name>`. Syncs use `direction`.
    pub fn open(
        name: &str,
        sysfs_roots: &[PathBuf],
        dev_root: &Path,
        direction: DmaDirection,
    ) -> Result<UdmaBuffer, LinuxBackendError> {
        let Some(class_dir) = sysfs_roots.iter().map(|root| root.join(name)).find(|dir| dir.is_dir()) else {
            let found = sysfs_roots
                .iter()
                .filter_map(|root| std::fs::read_dir(root).ok())
                .flatten()
                .filter_map(|entry| entry.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
                .collect();
            return Err(LinuxBackendError::UdmabufNotFound {
                name: name.to_string(),
                searched: sysfs_roots.to_vec(),
                found,
            });
        };
        let phys_addr = read_hex(&class_dir.join("phys_addr"))?;
        let size_path = class_dir.join("size");
        let size = read_decimal(&size_path)?;
        let size = usize::try_from(size).map_err(|_| LinuxBackendError::Parse {
            path: size_path,
            expected: "a buffer size that fits this machine's address space",
            found: size.to_string(),
        })?;
        if size == 0 {
            return Err(LinuxBackendError::EmptyBuffer { name: name.to_string(), class_dir });
        }
        let dma_coherent = read_dma_coherent(&class_dir.join("dma_coherent"))?;
        // Coherent buffers sync nothing: their attributes are neither needed nor opened.
        let sync = if dma_coherent { None } else { Some(SyncAttributes::open(&class_dir)?) };

        let node = dev_root.join(name);
        // Read-write, and deliberately without O_SYNC: see the type's documentation.
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(&node)
            .map_err(|source| LinuxBackendError::io("open the u-dma-buf node", &node, source))?;
        check_emulation_length(&file, &node, size)?;
        // SAFETY: the mapping is shared with the DMA engine, which writes it only while the
        // driver has handed this buffer to the hardware (the `Board` owns it by value while
        // armed and gives it back after `sync_for_cpu`), so no CPU-side slice exists while the
        // device writes. The node is a u-dma-buf, not a file another process truncates.
        let mapping = unsafe { MmapOptions::new().len(size).map_mut(&file) }
            .map_err(|source| LinuxBackendError::io("mmap the u-dma-buf", &node, source))?;

        Ok(UdmaBuffer {
            name: name.to_string(),
            class_dir,
            node,
            phys_addr,
            size,
            direction,
            sync,
            cache_syncs: 0,
            mapping,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The attribute directory in use.
    pub fn class_dir(&self) -> &Path {
        &self.class_dir
    }

    /// The device node mapped.
    pub fn node(&self) -> &Path {
        &self.node
    }

    pub fn phys_addr_value(&self) -> u64 {
        self.phys_addr
    }

    pub fn size(&self) -> usize {
        self.size
    }

    pub fn is_dma_coherent(&self) -> bool {
        self.sync.is_none()
    }

    pub fn direction(&self) -> DmaDirection {
        self.direction
    }

    /// Cache syncs written to the kernel since open (coherent buffers and empty spans skip them).
    pub fn cache_syncs(&self) -> u64 {
        self.cache_syncs
    }

    fn sync(&mut self, for_device: bool, offset: usize, len: usize) -> io::Result<()> {
        if offset.checked_add(len).is_none_or(|end| end > self.size) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("{}: sync of [{offset}, {offset} + {len}) outside the {}-byte buffer", self.name, self.size),
            ));
        }
        let Some(sync) = self.sync.as_mut().filter(|_| len > 0) else {
            return Ok(());
        };
        let mut digits = [[0u8; 20]; 3];
        let [offset_text, size_text, direction_text] = &mut digits;
        let steps = [
            (&mut sync.offset, decimal(offset_text, offset as u64)),
            (&mut sync.size, decimal(size_text, len as u64)),
            (&mut sync.direction, decimal(direction_text, self.direction as u64)),
            (if for_device { &mut sync.for_device } else { &mut sync.for_cpu }, "1"),
        ];
        for (attribute, value) in steps {
            attribute.write(value).map_err(|e| {
                io::Error::new(
                    e.kind(),
                    format!("{}: writing {value} to {}: {e}", self.name, attribute.path().display()),
                )
            })?;
        }
        self.cache_syncs += 1;
        Ok(())
    }
}

/// `value` in decimal, written into `buf` (no allocation on the frame path).
fn decimal(buf: &mut [u8; 20], value: u64) -> &str {
    let mut cursor = io::Cursor::new(&mut buf[..]);
    write!(cursor, "{value}").expect("a u64 has at most 20 digits");
    let len = cursor.position() as usize;
    std::str::from_utf8(&buf[..len]).expect("digits are ASCII")
}

/// u-dma-buf builds without `IS_DMA_COHERENT` have no `dma_coherent` attribute: not coherent.
fn read_dma_coherent(path: &Path) -> Result<bool, LinuxBackendError> {
    if !path.exists() {
        return Ok(false);
    }
    match read_decimal(path)? {
        0 => Ok(false),
        1 => Ok(true),
        other => {
            Err(LinuxBackendError::Parse { path: path.to_path_buf(), expected: "0 or 1", found: other.to_string() })
        }
    }
}

/// A regular file standing in for the node must cover the buffer: touching a mapping past
/// the end of a file raises SIGBUS.
fn check_emulation_length(file: &File, node: &Path, size: usize) -> Result<(), LinuxBackendError> {
    let metadata = file.metadata().map_err(|source| LinuxBackendError::io("stat the u-dma-buf node", node, source))?;
    if metadata.file_type().is_file() && metadata.len() < size as u64 {
        return Err(LinuxBackendError::EmulationFileTooShort {
            path: node.to_path_buf(),
            len: metadata.len(),
            needed: size as u64,
        });
    }
    Ok(())
}

impl DmaBuffer for UdmaBuffer {
    fn phys_addr(&self) -> u64 {
        self.phys_addr
    }

    fn len(&self) -> usize {
        self.size
    }

    fn as_slice(&self) -> &[u8] {
        &self.mapping
    }

    fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut self.mapping
    }

    fn sync_for_cpu(&mut self, offset: usize, len: usize) -> io::Result<()> {
        self.sync(false, offset, len)
    }

    fn sync_for_device(&mut self, offset: usize, len: usize) -> io::Result<()> {
        self.sync(true, offset, len)
    }
}
