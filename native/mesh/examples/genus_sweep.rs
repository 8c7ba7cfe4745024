//! The closing's genus as a function of its radius, for clouds of known genus: one JSON
//! line per cloud with the cloud's spacing and noise and the genus at each radius of a
//! ladder (in spacings; `LADDER=3,4,5` or the default's). The data behind the default radius rule (docs/cloud-template.md).
//!
//! `cargo run --release -p meshflow-mesh --example genus_sweep -- LIST.tsv DIR COND`
//! reads `DIR/<id>.<COND>.npy` for each line `id<TAB>genus<TAB>category` of LIST.tsv.
//! Each line also gives the default rule's choice (`chosen`: radius in spacings, genus,
//! components of the rung `persistence::choose_radius` takes; `rungs`: genus and components of
//! each rung that rule computed, `null` where the closing leaked).
use std::path::Path;

use meshflow_mesh::io::read_points;
use meshflow_mesh::progress::Progress;
use meshflow_mesh::wrap::grid::Grid;
use meshflow_mesh::wrap::{auto_radius, cloud, distance, euler, holes, persistence, support, LEAK_RATIO, MAX_GRID_NODES};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let ladder: Vec<f32> = std::env::var("LADDER")
        .map(|l| l.split(',').map(|s| s.parse().unwrap()).collect())
        .unwrap_or_else(|_| persistence::LADDER_SPACINGS.to_vec());
    // Without SUPPORT (or SUPPORT=none): the default rule, no support test. SUPPORT=a,b[,all]:
    // the support test with tau = a d + b sigma (all: every unsupported piece that touches
    // the outside is carved, not only the plugs of tunnels).
    let support = match std::env::var("SUPPORT").as_deref() {
        Ok("none") => None,
        Ok(s) => {
            let v: Vec<&str> = s.split(',').collect();
            Some(support::SupportRule { spacings: v[0].parse().unwrap(), noises: v[1].parse().unwrap(), plugs_only: v.get(2) != Some(&"all") })
        }
        Err(_) => None,
    };
    let list = std::fs::read_to_string(&args[0]).unwrap();
    for line in list.lines() {
        let f: Vec<&str> = line.split('\t').collect();
        let path = format!("{}/{}.{}.npy", args[1], f[0], args[2]);
        let points = read_points(Path::new(&path)).unwrap().positions;
        let progress = Progress::new();
        let t = std::time::Instant::now();
        let stats = cloud::analyse(&points, &progress).unwrap();
        let d = stats.spacing;
        let radii: Vec<f32> = ladder.iter().map(|s| s * d).collect();
        let base = auto_radius(d, stats.noise);
        // CURVE=0: only the default rule's choice (the whole curve costs every rung's closing).
        let (h, curve) = if std::env::var("CURVE").as_deref() == Ok("0") {
            (0.0, Vec::new())
        } else {
            let (grid, _) = Grid::fit_for_range(stats.bounds, base, *radii.last().unwrap(), MAX_GRID_NODES).unwrap();
            let distance = distance::band_distance(&grid, &stats.points, *radii.last().unwrap());
            let support = support.map(|s| s.at(d, stats.noise));
            (grid.h, persistence::genus_curve(&grid, &distance, &radii, LEAK_RATIO, support, &progress).unwrap())
        };
        let mut error = String::new();
        let mut holes_out = String::new();
        let chosen = persistence::choose_radius_with(&stats, MAX_GRID_NODES, support, &progress)
            .map(|mut c| {
                let s = &c.ladder[c.ladder.iter().position(|s| s.radius == c.radius).unwrap()];
                // HOLES=1: the chosen rung after the hole test (`wrap::holes`): genus,
                // pieces, lines accepted, groups reopened.
                if std::env::var("HOLES").as_deref() == Ok("1") {
                    let t0 = std::time::Instant::now();
                    let r = holes::reopen_holes(&c.grid, &stats.points, d, c.radius, &mut c.field.values, &progress).unwrap();
                    let t = euler::topology(&c.grid, &c.field.values);
                    holes_out = format!(
                        ",\"holes\":[{},{},{},{},{},{}]",
                        t.genus, t.components, r.candidates, r.lines, r.reopened, t0.elapsed().as_millis()
                    );
                }
                let rungs: Vec<String> = c
                    .ladder
                    .iter()
                    .map(|s| if s.encloses { format!("[{},{}]", s.genus, s.components) } else { "null".into() })
                    .collect();
                format!("[{},{},{}],\"rungs\":[{}]", c.radius / d, s.genus, s.components, rungs.join(","))
            })
            .unwrap_or_else(|e| {
                error = e.to_string();
                "null,\"rungs\":[]".into()
            });
        let g: Vec<String> = curve.iter().map(|s| if s.encloses { format!("{}", s.genus) } else { "null".into() }).collect();
        let c: Vec<String> = curve.iter().map(|s| format!("{}", s.components)).collect();
        println!(
            "{{\"id\":\"{}\",\"gt\":{},\"cat\":\"{}\",\"cond\":\"{}\",\"d\":{},\"noise\":{},\"h\":{},\"base\":{},\"ladder\":{:?},\"genus\":[{}],\"comp\":[{}],\"chosen\":{}{},\"error\":{:?},\"ms\":{}}}",
            f[0], f[1], f[2], args[2], d, stats.noise, h, base, ladder, g.join(","), c.join(","), chosen, holes_out, error,
            t.elapsed().as_millis()
        );
    }
}
