//! The backends on the device: Linux UIO (registers and the interrupt), u-dma-buf (DMA
//! buffers with explicit cache maintenance) and spidev (the Sivers chip).
//!
//! Every path comes from [`LinuxBackendConfig`](crate::linux::LinuxBackendConfig), so the same code runs against an emulated tree
//! in a directory. What an emulation has to provide:
//!
//! | device | on the board | emulated |
//! |---|---|---|
//! | UIO device | `<sysfs_uio_root>/uioN/name`, `.../maps/mapM/size` (hex) | the same files |
//! | UIO registers | `<dev_root>/uioN`, map M mmapped at offset M × page size | a regular file of at least (M × page size + map size) bytes, mmapped; or a Unix-domain stream socket serving map 0 access by access (protocol in [`SocketRegisters`](crate::linux::SocketRegisters)), so that the emulator sees every write |
//! | UIO interrupt | `<dev_root>/uioN`: 4-byte read = count, 4-byte write 1/0 = enable/disable; held under an exclusive `flock` (the board's lock: a second program is refused, `BoardInUse`) | `core_irq_node`: a Unix-domain stream socket with the same 4-byte semantics |
//! | u-dma-buf | `<dev_root>/<name>`, attributes in `<sysfs_udmabuf_roots[i]>/<name>/` | a regular file of `size` bytes, attribute files |
//! | spidev | `spidev` (`/dev/spidevB.C`), SPI_IOC_MESSAGE | `spidev`: a Unix-domain stream socket (protocol in [`SocketSpiBus`](crate::linux::SocketSpiBus)) |

mod socket_registers;
mod spi_socket;
mod spidev;
mod sysfs;
mod udmabuf;
mod uio;

use std::io;
use std::path::{Path, PathBuf};

use rascene_proto::regmap::{core, dma, linux as linux_names};
use rascene_proto::ConfigError;
use serde::Deserialize;
use thiserror::Error;
use tracing::info;

use crate::backend::{BoardParts, DmaBuffer, SpiBus};
use crate::comm::CommParts;

pub use self::socket_registers::{
    open_uio_registers, SocketRegisters, BROKEN_CONNECTION_READ, SOCKET_REGISTER_ANSWER_TIMEOUT, SOCKET_REGISTER_READ,
    SOCKET_REGISTER_REQUEST_BYTES, SOCKET_REGISTER_WRITE,
};
pub use self::spi_socket::{SocketSpiBus, SOCKET_SPI_ANSWER_TIMEOUT};
pub use self::spidev::{full_duplex_transfer, SpiSettings, SpidevBus, SPI_BITS_PER_WORD};
pub use self::udmabuf::{DmaDirection, UdmaBuffer};
pub use self::uio::{
    find_uio_device, list_uio_devices, page_size, UioDevice, UioInterrupt, UioListing, UioMap, UioRegisters,
};

/// The UIO map that holds the registers of both the sensing core and the DMA (REGISTER_MAP.md).
pub const REGISTER_MAP_INDEX: usize = 0;

/// Accepted `spi_speed_hz`: the Sivers chip's SPI is specified up to tens of MHz; below 100 kHz
/// a 2 KiB beam table takes longer than a frame period.
pub const SPI_SPEED_HZ_RANGE: std::ops::RangeInclusive<u32> = 100_000..=50_000_000;
/// Accepted `spi_max_transfer_bytes`: one Sivers beam table (2 bytes of header + 2048 bytes)
/// must fit; spidev's `bufsiz` parameter cannot exceed 4 MiB in practice.
pub const SPI_MAX_TRANSFER_BYTES_RANGE: std::ops::RangeInclusive<usize> = 2050..=(4 << 20);
/// Accepted number of Rx buffers: at least one to arm, at most what is worth allocating.
pub const RX_BUFFER_COUNT_RANGE: std::ops::RangeInclusive<usize> = 1..=16;

/// Where the Linux interfaces of the board are. Every key is optional; the defaults are the
/// device's own paths and names (`proto/REGISTER_MAP.md`).
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinuxBackendConfig {
    /// The UIO class directory. Default `/sys/class/uio`.
    pub sysfs_uio_root: PathBuf,
    /// u-dma-buf class directories, searched in order. Default `/sys/class/u-dma-buf` (u-dma-buf
    /// v2 and later) then `/sys/class/udmabuf` (older releases).
    pub sysfs_udmabuf_roots: Vec<PathBuf>,
    /// The directory of the device nodes `uioN` and `<u-dma-buf name>`. Default `/dev`.
    pub dev_root: PathBuf,
    /// The UIO name of the sensing core (its device-tree node name). Default `rascene-core`.
    pub core_uio_name: String,
    /// The UIO name of the AXI DMA. Default `rascene-dma`.
    pub dma_uio_name: String,
    /// The interrupt channel, when not the core's own `<dev_root>/uioN`: a UIO device node or a
    /// Unix-domain stream socket speaking the same 4-byte protocol (an emulated board).
    /// Default: none, the core's UIO node.
    pub core_irq_node: Option<PathBuf>,
    /// The u-dma-buf of the Tx burst. Default `rascene-tx`.
    pub tx_buffer: String,
    /// The u-dma-bufs the Rx bursts rotate through. Default `rascene-rx0`, `rascene-rx1`,
    /// `rascene-rx2`.
    pub rx_buffers: Vec<String>,
    /// The spidev node of the Sivers chip, or a Unix-domain stream socket of an emulated board.
    /// Default `/dev/spidev1.0`.
    pub spidev: PathBuf,
    /// SPI mode 0 to 3 (CPOL << 1 | CPHA). Default 0.
    pub spi_mode: u8,
    /// SPI clock, Hz, within [`SPI_SPEED_HZ_RANGE`]. Default 10 000 000.
    pub spi_speed_hz: u32,
    /// The longest transfer spidev accepts: its `bufsiz` module parameter. Default 4096.
    pub spi_max_transfer_bytes: usize,
    /// The UIO name of the communication stream's MM2S-only DMA (register map 1.1). Default
    /// `rascene-comm-dma`; a device tree without it runs without the payload stream.
    pub comm_dma_uio_name: String,
    /// The two u-dma-bufs of the communication stream. Default `rascene-comm0`, `rascene-comm1`.
    pub comm_buffers: Vec<String>,
}

impl Default for LinuxBackendConfig {
    fn default() -> Self {
        LinuxBackendConfig {
            sysfs_uio_root: PathBuf::from("/sys/class/uio"),
            sysfs_udmabuf_roots: vec![PathBuf::from("/sys/class/u-dma-buf"), PathBuf::from("/sys/class/udmabuf")],
            dev_root: PathBuf::from("/dev"),
            core_uio_name: linux_names::CORE_UIO_NAME.to_string(),
            dma_uio_name: linux_names::DMA_UIO_NAME.to_string(),
            core_irq_node: None,
            tx_buffer: linux_names::TX_BUFFER_NAME.to_string(),
            rx_buffers: linux_names::RX_BUFFER_NAMES.iter().map(|n| n.to_string()).collect(),
            spidev: PathBuf::from("/dev/spidev1.0"),
            spi_mode: 0,
            spi_speed_hz: 10_000_000,
            spi_max_transfer_bytes: 4096,
            comm_dma_uio_name: linux_names::COMM_DMA_UIO_NAME.to_string(),
            comm_buffers: linux_names::COMM_BUFFER_NAMES.iter().map(|n| n.to_string()).collect(),
        }
    }
}

impl LinuxBackendConfig {
    /// Checks every key against its accepted values; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.sysfs_udmabuf_roots.is_empty() {
            return Err(invalid("sysfs_udmabuf_roots", "[]", "at least one directory"));
        }
        for (field, name) in [("core_uio_name", &self.core_uio_name), ("dma_uio_name", &self.dma_uio_name)] {
            if name.is_empty() {
                return Err(invalid(field, "\"\"", "a non-empty UIO device name"));
            }
        }
        if self.core_uio_name == self.dma_uio_name {
            return Err(invalid(
                "dma_uio_name",
                format!("{:?}", self.dma_uio_name),
                "a name other than core_uio_name: the core and the DMA are separate UIO devices",
            ));
        }
        check_buffer_name("tx_buffer", &self.tx_buffer)?;
        if self.comm_buffers.len() != 2 {
            return Err(invalid(
                "comm_buffers",
                format!("{} names", self.comm_buffers.len()),
                "exactly 2 u-dma-buf names",
            ));
        }
        for name in &self.comm_buffers {
            check_buffer_name("comm_buffers", name)?;
        }
        if !RX_BUFFER_COUNT_RANGE.contains(&self.rx_buffers.len()) {
            return Err(invalid(
                "rx_buffers",
                format!("{} names", self.rx_buffers.len()),
                format!("{} to {} u-dma-buf names", RX_BUFFER_COUNT_RANGE.start(), RX_BUFFER_COUNT_RANGE.end()),
            ));
        }
        for (k, name) in self.rx_buffers.iter().enumerate() {
            check_buffer_name("rx_buffers", name)?;
            if *name == self.tx_buffer || self.rx_buffers[..k].contains(name) {
                return Err(invalid(
                    "rx_buffers",
                    format!("{name:?}"),
                    "names used once, and not the tx_buffer: two buffers on one memory would corrupt frames",
                ));
            }
        }
        if self.spi_mode > 3 {
            return Err(invalid("spi_mode", self.spi_mode.to_string(), "0 to 3"));
        }
        if !SPI_SPEED_HZ_RANGE.contains(&self.spi_speed_hz) {
            return Err(invalid(
                "spi_speed_hz",
                self.spi_speed_hz.to_string(),
                format!("{} to {} Hz", SPI_SPEED_HZ_RANGE.start(), SPI_SPEED_HZ_RANGE.end()),
            ));
        }
        if !SPI_MAX_TRANSFER_BYTES_RANGE.contains(&self.spi_max_transfer_bytes) {
            return Err(invalid(
                "spi_max_transfer_bytes",
                self.spi_max_transfer_bytes.to_string(),
                format!(
                    "{} to {} bytes (a Sivers beam table is one {}-byte transfer)",
                    SPI_MAX_TRANSFER_BYTES_RANGE.start(),
                    SPI_MAX_TRANSFER_BYTES_RANGE.end(),
                    SPI_MAX_TRANSFER_BYTES_RANGE.start()
                ),
            ));
        }
        Ok(())
    }

    fn spi_settings(&self) -> SpiSettings {
        SpiSettings {
            mode: self.spi_mode,
            speed_hz: self.spi_speed_hz,
            max_transfer_bytes: self.spi_max_transfer_bytes,
        }
    }
}

/// A u-dma-buf name is a file name under `dev_root` and the class directories.
fn check_buffer_name(field: &'static str, name: &str) -> Result<(), ConfigError> {
    if name.is_empty() || name.contains('/') || name == "." || name == ".." {
        return Err(invalid(field, format!("{name:?}"), "a u-dma-buf device name: non-empty, no '/'"));
    }
    Ok(())
}

fn invalid(field: &'static str, value: impl Into<String>, accepted: impl Into<String>) -> ConfigError {
    ConfigError::out_of_range(field, value.into(), accepted)
}

/// Why the Linux backends could not be opened. Every variant names the path or key involved
/// and what was expected there.
#[derive(Debug, Error)]
pub enum LinuxBackendError {
    #[error("{0}")]
    Config(#[from] ConfigError),
    #[error("cannot {action} {}: {source}", .path.display())]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{}: expected {expected}, found {found:?}", .path.display())]
    Parse { path: PathBuf, expected: &'static str, found: String },
    #[error("no UIO device named {name} under {} (found: {})", .root.display(), describe_listings(.found))]
    UioNotFound { name: String, root: PathBuf, found: Vec<UioListing> },
    #[error("{} UIO devices are named {name} under {} ({}); the device tree must name each device once",
        .matches.len(), .root.display(), .matches.join(", "))]
    UioAmbiguous { name: String, root: PathBuf, matches: Vec<String> },
    #[error("UIO device {name} ({}) has no map {map}: it has {available} (see {}/maps)",
        .node.display(), .sysfs_dir.display())]
    NoSuchMap { name: String, node: PathBuf, sysfs_dir: PathBuf, map: usize, available: usize },
    #[error("UIO device {name} map {map} is {size:#x} bytes; the register map needs at least {needed:#x}")]
    MapTooSmall { name: String, map: usize, size: usize, needed: usize },
    #[error("{}: {what}", .path.display())]
    WrongNodeKind { path: PathBuf, what: String },
    #[error(
        "{}: the board is in use: another program holds it (a running rascened, a bring-up or a \
         calibration); stop that one first (`systemctl stop rascened`)", .path.display()
    )]
    BoardInUse { path: PathBuf },
    #[error("{}: a regular file standing in for a device must hold at least {needed} bytes, it holds {len}", .path.display())]
    EmulationFileTooShort { path: PathBuf, len: u64, needed: u64 },
    #[error("no u-dma-buf named {name}: none of {} has it (found: {})",
        .searched.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "),
        if .found.is_empty() { "none".to_string() } else { .found.join(", ") })]
    UdmabufNotFound { name: String, searched: Vec<PathBuf>, found: Vec<String> },
    #[error("u-dma-buf {name} at {}: size 0; the buffer must hold at least one frame burst", .class_dir.display())]
    EmptyBuffer { name: String, class_dir: PathBuf },
    #[error(
        "u-dma-bufs {first} [{first_start:#x}, {first_end:#x}) and {second} [{second_start:#x}, {second_end:#x}) \
             overlap in physical memory"
    )]
    BuffersOverlap {
        first: String,
        first_start: u64,
        first_end: u64,
        second: String,
        second_start: u64,
        second_end: u64,
    },
    #[error("{}: not a spidev device (the {request} ioctl answered ENOTTY); the `spidev` key must name the Sivers \
             chip's /dev/spidevB.C", .path.display())]
    NotSpidev { path: PathBuf, request: &'static str },
    #[error("{}: spidev refused {setting} = {value}: {source}", .path.display())]
    SpiSetup {
        path: PathBuf,
        setting: &'static str,
        value: u32,
        #[source]
        source: io::Error,
    },
    #[error("{}: spidev reads back mode {found_mode} and {found_bits} bits per word, configured mode {mode} and \
             {SPI_BITS_PER_WORD} bits", .path.display())]
    SpiReadBack { path: PathBuf, mode: u8, found_mode: u32, found_bits: u8 },
}

impl LinuxBackendError {
    pub(crate) fn io(action: &'static str, path: &Path, source: io::Error) -> Self {
        LinuxBackendError::Io { action, path: path.to_path_buf(), source }
    }
}

fn describe_listings(found: &[UioListing]) -> String {
    if found.is_empty() {
        return "no UIO devices".to_string();
    }
    found.iter().map(|listing| listing.to_string()).collect::<Vec<_>>().join(", ")
}

/// Opens everything the board needs: the core and DMA registers (UIO map 0 of each, checked
/// against the register map's sizes), the core's interrupt, the Sivers spidev, the Tx buffer
/// (synced towards the device) and the Rx buffers (synced from the device), which must not
/// overlap in physical memory. Returns the parts and the Rx buffers, in `rx_buffers` order.
pub fn open_linux_board_parts(
    config: &LinuxBackendConfig,
) -> Result<(BoardParts, Vec<Box<dyn DmaBuffer>>), LinuxBackendError> {
    config.validate()?;
    let core_device = find_uio_device(&config.sysfs_uio_root, &config.dev_root, &config.core_uio_name)?;
    let dma_device = find_uio_device(&config.sysfs_uio_root, &config.dev_root, &config.dma_uio_name)?;
    let core_registers = open_uio_registers(&core_device, REGISTER_MAP_INDEX, core::MAP_SIZE)?;
    let dma_registers = open_uio_registers(&dma_device, REGISTER_MAP_INDEX, dma::MAP_SIZE)?;
    let irq = match &config.core_irq_node {
        Some(node) => UioInterrupt::open(node)?,
        None => core_device.open_interrupt()?,
    };
    let spi: Box<dyn SpiBus> = if is_socket(&config.spidev) {
        Box::new(SocketSpiBus::connect(&config.spidev, config.spi_max_transfer_bytes)?)
    } else {
        Box::new(SpidevBus::open(&config.spidev, config.spi_settings())?)
    };

    let open_buffer =
        |name: &str, direction| UdmaBuffer::open(name, &config.sysfs_udmabuf_roots, &config.dev_root, direction);
    let tx_buffer = open_buffer(&config.tx_buffer, DmaDirection::ToDevice)?;
    let rx_buffers = config
        .rx_buffers
        .iter()
        .map(|name| open_buffer(name, DmaDirection::FromDevice))
        .collect::<Result<Vec<_>, _>>()?;
    check_no_overlap(std::iter::once(&tx_buffer).chain(&rx_buffers))?;

    info!(
        core = %core_device.node.display(),
        dma = %dma_device.node.display(),
        irq = %irq.path().display(),
        spidev = %config.spidev.display(),
        tx = format!("{} {:#x}+{}", tx_buffer.name(), tx_buffer.phys_addr_value(), tx_buffer.size()),
        rx_buffers = rx_buffers.len(),
        dma_coherent = tx_buffer.is_dma_coherent(),
        "Linux board backends opened"
    );
    let parts = BoardParts {
        core: core_registers,
        dma: dma_registers,
        irq: Box::new(irq),
        spi,
        tx_buffer: Box::new(tx_buffer),
    };
    let rx = rx_buffers.into_iter().map(|buffer| Box::new(buffer) as Box<dyn DmaBuffer>).collect();
    Ok((parts, rx))
}

/// The communication stream's parts (register map 1.1), or `None` when the device tree has
/// no `comm_dma_uio_name` device (a 1.0 bitstream). Its buffers must exist once the DMA does.
pub fn open_linux_comm_parts(config: &LinuxBackendConfig) -> Result<Option<CommParts>, LinuxBackendError> {
    config.validate()?;
    let comm_device = match find_uio_device(&config.sysfs_uio_root, &config.dev_root, &config.comm_dma_uio_name) {
        Ok(device) => device,
        Err(LinuxBackendError::UioNotFound { .. }) => return Ok(None),
        Err(e) => return Err(e),
    };
    let core_device = find_uio_device(&config.sysfs_uio_root, &config.dev_root, &config.core_uio_name)?;
    let core = open_uio_registers(&core_device, REGISTER_MAP_INDEX, core::MAP_SIZE)?;
    let dma = open_uio_registers(&comm_device, REGISTER_MAP_INDEX, dma::MAP_SIZE)?;
    let open =
        |name: &String| UdmaBuffer::open(name, &config.sysfs_udmabuf_roots, &config.dev_root, DmaDirection::ToDevice);
    let (first, second) = (open(&config.comm_buffers[0])?, open(&config.comm_buffers[1])?);
    check_no_overlap([&first, &second].into_iter())?;
    info!(comm_dma = %comm_device.node.display(), buffers = ?config.comm_buffers, "communication stream backends opened");
    Ok(Some(CommParts { core, dma, buffers: [Box::new(first), Box::new(second)] }))
}

fn is_socket(path: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::metadata(path).is_ok_and(|m| m.file_type().is_socket())
}

fn check_no_overlap<'a>(buffers: impl Iterator<Item = &'a UdmaBuffer>) -> Result<(), LinuxBackendError> {
    let mut spans: Vec<(u64, u64, &str)> =
        buffers.map(|b| (b.phys_addr_value(), b.phys_addr_value().saturating_add(b.size() as u64), b.name())).collect();
    spans.sort_unstable();
    for pair in spans.windows(2) {
        let ((first_start, first_end, first), (second_start, second_end, second)) = (pair[0], pair[1]);
        if second_start < first_end {
            return Err(LinuxBackendError::BuffersOverlap {
                first: first.to_string(),
                first_start,
                first_end,
                second: second.to_string(),
                second_start,
                second_end,
            });
        }
    }
    Ok(())
}
