//! The plotting toolkit writes valid PNGs of the requested size, traces contours where the
//! field crosses the level, and refuses unusable figures.

use fahex_ground::plot::{
    contour_segments, format_number, Contour, Figure, Grid, HeatMap, LineChart, Marker, Panel,
    PlotError, Polyline, Rgb, Series,
};

fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

fn out_dir() -> std::path::PathBuf {
    let d = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("plot_png");
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn line_and_heat_panels_write_a_png() {
    let t: Vec<f64> = (0..200).map(|k| k as f64 * 0.05).collect();
    let chart = LineChart::new("damped oscillations")
        .x_label("t [s]")
        .y_label("x [m]")
        .series(Series::from_xy(
            "cos",
            &t,
            &t.iter()
                .map(|x| (-0.3 * x).exp() * x.cos())
                .collect::<Vec<_>>(),
        ))
        .series(Series::from_xy(
            "sin",
            &t,
            &t.iter()
                .map(|x| (-0.3 * x).exp() * x.sin())
                .collect::<Vec<_>>(),
        ))
        .series(Series::new(
            "gap",
            vec![
                (0.0, 0.5),
                (2.0, 0.6),
                (f64::NAN, 0.0),
                (4.0, 0.6),
                (6.0, 0.5),
            ],
        ));
    let field = Grid::from_fn(60, 50, (-1.0, 1.0), (-1.0, 1.0), |x, y| x * x + 2.0 * y * y);
    let mut masked = field.clone();
    masked.values[0] = f64::NAN;
    let heat = HeatMap::new("bowl", masked)
        .labels("x", "y")
        .value_label("x² + 2y²")
        .contour(Contour {
            field: field.clone(),
            level: 0.5,
            label: "level 0.5".into(),
            color: Rgb(255, 255, 255),
        })
        .line(Polyline {
            points: vec![(-1.0, -1.0), (1.0, 1.0)],
            label: "diagonal".into(),
            color: Rgb(220, 40, 40),
        })
        .marker(Marker {
            x: 0.0,
            y: 0.0,
            label: "min".into(),
            color: Rgb(0, 0, 0),
        });
    let path = out_dir().join("panels.png");
    Figure::new(1100, 450)
        .title("plot toolkit")
        .cols(2)
        .panel(Panel::Lines(chart))
        .panel(Panel::Heat(heat))
        .save_png(&path)
        .unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(png_size(&bytes), (1100, 450));
    assert!(bytes.len() > 10_000);
}

#[test]
fn contour_of_a_circle_lies_on_the_circle() {
    let g = Grid::from_fn(81, 81, (-1.0, 1.0), (-1.0, 1.0), |x, y| x * x + y * y);
    let segs = contour_segments(&g, 0.25);
    assert!(segs.len() > 40);
    for (a, b) in segs {
        for p in [a, b] {
            let r = (p.0 * p.0 + p.1 * p.1).sqrt();
            assert!((r - 0.5).abs() < 2e-3, "{p:?} at radius {r}");
        }
    }
    // A level outside the field's range gives nothing.
    assert!(contour_segments(&g, 5.0).is_empty());
}

#[test]
fn unusable_figures_are_refused() {
    let empty = Figure::new(400, 300);
    assert!(matches!(
        empty.save_png(&out_dir().join("x.png")),
        Err(PlotError::Invalid(_))
    ));
    let bad_grid = Grid {
        nx: 1,
        ny: 3,
        x_range: (0.0, 1.0),
        y_range: (0.0, 1.0),
        values: vec![0.0; 3],
    };
    let fig = Figure::new(400, 300).panel(Panel::Heat(HeatMap::new("bad", bad_grid)));
    assert!(matches!(
        fig.save_png(&out_dir().join("y.png")),
        Err(PlotError::Invalid(_))
    ));
    let chart = Figure::new(400, 300).panel(Panel::Lines(LineChart::new("ok")));
    let err = chart
        .save_png(std::path::Path::new("/nonexistent-dir/z.png"))
        .unwrap_err();
    assert!(matches!(err, PlotError::Write { .. }), "{err}");
}

#[test]
fn number_format() {
    assert_eq!(format_number(0.0), "0");
    assert_eq!(format_number(1.43e6), "1.43e6");
    assert_eq!(format_number(1.5e6), "1.5e6");
    assert_eq!(format_number(2e-5), "2e-5");
    assert_eq!(format_number(0.8148), "0.8148");
    assert_eq!(format_number(12.5), "12.5");
    assert_eq!(format_number(-3.0), "-3");
}
