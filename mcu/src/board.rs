//! The bare-metal side: start-up, stack painting, SysTick timing, semihosting output.
//!
//! Output lines (one semihosting write each):
//! - `P …` one per period ([`fahex_mcu::write_record`]);
//! - `T <period> <ticks>` the SysTick ticks of that period's computation;
//! - `R <key> <value>` the figures: `cpu`, `board`, `periods`, `workspace_bytes`,
//!   `stack_bytes`, `flash_bytes`, `static_ram_bytes`, `calibration_instructions`,
//!   `calibration_ticks`;
//! - `E <error>` when the loop stops early, then the program exits with failure.

use core::fmt::Write;
use core::ptr::{addr_of, addr_of_mut};

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::SYST;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hio};
use fahex_mcu::{initial_state, period, setup, write_record, FlightWorkspace, PERIODS};

/// The NMPC workspace: a static built at compile time, so that the stack holds only the call
/// frames (building it at run time would put a temporary of its size on the stack).
static mut WORKSPACE: FlightWorkspace = FlightWorkspace::EMPTY;

/// The word the free stack is painted with.
const PAINT: u32 = 0x5AA5_C33C;

/// Loop iterations of the SysTick calibration (two instructions each).
const CALIBRATION_LOOPS: u32 = 1 << 20;

extern "C" {
    // cortex-m-rt's linker script: the statics end at `__sheap`, the stack starts at
    // `_stack_start` (top of RAM) and grows down towards it; `.data`'s image in flash starts
    // at `__sidata`.
    static __sheap: u32;
    static _stack_start: u32;
    static __sidata: u32;
    static __sdata: u32;
    static __edata: u32;
    static __sbss: u32;
    static __ebss: u32;
}

/// One output line, built in place and written with one semihosting call.
struct Line {
    buf: [u8; 512],
    len: usize,
}

impl Line {
    const fn new() -> Self {
        Line {
            buf: [0; 512],
            len: 0,
        }
    }

    fn send(&mut self) {
        if self.len < self.buf.len() {
            self.buf[self.len] = b'\n';
            self.len += 1;
        }
        if let Ok(mut out) = hio::hstdout() {
            let _ = out.write_all(&self.buf[..self.len]);
        }
        self.len = 0;
    }
}

impl Write for Line {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let b = s.as_bytes();
        let end = self.len + b.len();
        // One byte is kept for the newline.
        if end >= self.buf.len() {
            return Err(core::fmt::Error);
        }
        self.buf[self.len..end].copy_from_slice(b);
        self.len = end;
        Ok(())
    }
}

/// Paint the words in `[from, to)` (volatile: the stack below the caller is not otherwise
/// written). Out of line, so that its own frame sits above `to`.
#[inline(never)]
fn paint(from: *mut u32, to: *mut u32) {
    let mut p = from;
    while p < to {
        // SAFETY: `[from, to)` is free RAM between the statics and the live stack.
        unsafe {
            p.write_volatile(PAINT);
            p = p.add(1);
        }
    }
}

/// The lowest address the stack has reached: the first word above `from` that is no longer
/// painted.
fn high_water(from: *const u32, to: *const u32) -> *const u32 {
    let mut p = from;
    while p < to {
        // SAFETY: reads within the painted region.
        if unsafe { p.read_volatile() } != PAINT {
            break;
        }
        p = unsafe { p.add(1) };
    }
    p
}

/// SysTick ticks since `start` (a 24-bit down-counter).
fn ticks_since(start: u32) -> u32 {
    start.wrapping_sub(SYST::get_current()) & 0x00FF_FFFF
}

/// A loop of exactly `2·n` instructions (`subs`, `bne`), to relate SysTick ticks to
/// instructions under QEMU's `-icount`.
#[inline(never)]
fn spin(n: u32) {
    // SAFETY: register-only loop.
    unsafe {
        core::arch::asm!(
            "2:",
            "subs {0}, {0}, #1",
            "bne 2b",
            inout(reg) n => _,
            options(nomem, nostack),
        );
    }
}

fn addr(p: *const u32) -> usize {
    p as usize
}

#[entry]
fn main() -> ! {
    let sheap = addr_of!(__sheap);
    let top = addr_of!(_stack_start);
    // Leave the frames of this function and of `paint` alone.
    let sp = cortex_m::register::msp::read() as usize;
    paint(sheap as *mut u32, (sp - 256) as *mut u32);

    let mut line = Line::new();
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        fail(&mut line, "peripherals taken");
    };
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();

    let start = SYST::get_current();
    spin(CALIBRATION_LOOPS);
    let calibration_ticks = ticks_since(start);

    // SAFETY: the only reference to the static, taken once.
    let ws = unsafe { &mut *addr_of_mut!(WORKSPACE) };
    let s = match setup() {
        Ok(s) => s,
        Err(e) => {
            let _ = write!(line, "E setup {e:?}");
            line.send();
            fail(&mut line, "setup");
        }
    };
    let mut x = match initial_state() {
        Ok(x) => x,
        Err(_) => fail(&mut line, "initial state"),
    };
    for k in 0..PERIODS as u32 {
        let t0 = SYST::get_current();
        let r = period(&s, ws, &mut x, k);
        let ticks = ticks_since(t0);
        match r {
            Ok(r) => {
                let _ = write_record(&mut line, &r);
                line.send();
                let _ = write!(line, "T {k} {ticks}");
                line.send();
            }
            Err(e) => {
                let _ = write!(line, "E period {k} {e:?}");
                line.send();
                fail(&mut line, "period");
            }
        }
    }

    let lowest = high_water(sheap, top);
    let (sdata, edata) = (addr(addr_of!(__sdata)), addr(addr_of!(__edata)));
    let (sbss, ebss) = (addr(addr_of!(__sbss)), addr(addr_of!(__ebss)));
    let sidata = addr(addr_of!(__sidata));
    let figures: [(&str, usize); 8] = [
        ("periods", PERIODS),
        ("workspace_bytes", core::mem::size_of::<FlightWorkspace>()),
        ("stack_bytes", addr(top) - addr(lowest)),
        // Vector table, code and read-only data (all before `.data`'s image), and that image.
        ("flash_bytes", sidata + (edata - sdata)),
        ("static_ram_bytes", (edata - sdata) + (ebss - sbss)),
        ("calibration_instructions", 2 * CALIBRATION_LOOPS as usize),
        ("calibration_ticks", calibration_ticks as usize),
        ("stack_region_bytes", addr(top) - addr(sheap)),
    ];
    let _ = write!(line, "R cpu cortex-m7");
    line.send();
    let _ = write!(line, "R board mps2-an500");
    line.send();
    for (key, value) in figures {
        let _ = write!(line, "R {key} {value}");
        line.send();
    }
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::wfi();
    }
}

fn fail(line: &mut Line, why: &str) -> ! {
    let _ = write!(line, "E {why}");
    line.send();
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    let mut line = Line::new();
    let _ = write!(line, "E panic {info}");
    line.send();
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
