//! Prints a flight log, one record per line: `cargo run -p fahex-firmware --example log_dump -- FILE`.
use fahex_firmware::flightlog::{LogReader, Record};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).ok_or("usage: log_dump FILE")?;
    let mut rd = LogReader::new(std::fs::File::open(path)?)?;
    println!("{:?}", rd.header());
    while let Some(r) = rd.next_record()? {
        match r {
            Record::Period(p) => println!(
                "{:8.3} {:?} p=({:+.3},{:+.3},{:+.3}) age={:.3} f=({:+.2},{:+.2},{:+.2}) w=({:+.2},{:+.2},{:+.2}) solve={:?}",
                p.t_s, p.mode, p.position_m[0], p.position_m[1], p.position_m[2], p.mocap_age_s,
                p.force_cmd_n[0], p.force_cmd_n[1], p.force_cmd_n[2],
                p.rate_cmd[0], p.rate_cmd[1], p.rate_cmd[2], p.solve
            ),
            other => println!("{other:?}"),
        }
    }
    eprintln!("{} corrupt frames, {} truncated", rd.corrupt, rd.truncated);
    Ok(())
}
