//! Properties of a study's jobs, their shard assignment and their result files, through the
//! library.

use std::collections::HashSet;
use std::path::Path;

use fahex_ground::sweep::record::{JobOptimum, JobOutcome, JobRecord};
use fahex_ground::sweep::shard::Shard;
use fahex_ground::sweep::spec;
use proptest::prelude::*;

fn study(classes: &[&str], seeds: &[u64], n: &[usize], mu: &[f64]) -> spec::Study {
    let quote = |v: &[&str]| {
        v.iter()
            .map(|c| format!("\"{c}\""))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let list = |v: Vec<String>| v.join(", ");
    let text = format!(
        "class = [{}]\nseeds = [{}]\nn = [{}]\nmu = [{}]\ntask = [\"lift\", \"manipulation\"]\n",
        quote(classes),
        list(seeds.iter().map(u64::to_string).collect()),
        list(n.iter().map(usize::to_string).collect()),
        list(mu.iter().map(|m| format!("{m:?}")).collect()),
    );
    spec::parse(&text, "study.toml", Path::new(".")).unwrap()
}

proptest! {
    #[test]
    fn every_job_is_in_exactly_one_shard(jobs in 0usize..300, n in 1usize..40) {
        let mut seen = vec![0usize; jobs];
        for k in 0..n {
            let shard = Shard::new(k, n).unwrap();
            let mine: Vec<usize> = shard.jobs(jobs).collect();
            prop_assert!(mine.windows(2).all(|w| w[0] < w[1]));
            prop_assert_eq!(&mine, &(0..jobs).filter(|&i| shard.owns(i)).collect::<Vec<_>>());
            for i in mine {
                seen[i] += 1;
            }
        }
        prop_assert!(seen.iter().all(|&c| c == 1));
    }

    #[test]
    fn shard_text_round_trips_and_out_of_range_is_refused(k in 0usize..100, n in 1usize..100) {
        let text = format!("{k}/{n}");
        match text.parse::<Shard>() {
            Ok(s) => {
                prop_assert!(k < n);
                prop_assert_eq!(s.to_string(), text);
            }
            Err(e) => {
                prop_assert!(k >= n);
                prop_assert!(e.contains("out of range"), "{}", e);
            }
        }
    }

    #[test]
    fn the_jobs_are_the_cartesian_product_once_each(
        classes in proptest::sample::subsequence(vec!["pctr", "sctr", "gtr"], 1..=3),
        seeds in proptest::collection::hash_set(0u64..1000, 1..5),
        n in proptest::sample::subsequence(vec![1usize, 5, 10, 20], 1..=4),
        mu in proptest::collection::hash_set(1u32..100, 1..3),
    ) {
        let seeds: Vec<u64> = seeds.into_iter().collect();
        let mu: Vec<f64> = mu.into_iter().map(|m| f64::from(m) / 8.0).collect();
        let s = study(&classes, &seeds, &n, &mu);
        let jobs = s.jobs();
        prop_assert_eq!(jobs.len(), classes.len() * seeds.len() * n.len() * mu.len() * 2);
        prop_assert_eq!(jobs.len(), s.job_count());
        let mut combos = HashSet::new();
        let mut names = HashSet::new();
        for (i, j) in jobs.iter().enumerate() {
            prop_assert_eq!(j.index, i);
            prop_assert!(names.insert(j.name.clone()));
            prop_assert!(j.name.chars().all(|c| c.is_ascii_alphanumeric() || "._-".contains(c)));
            let p = &j.params;
            prop_assert!(classes.contains(&p.class.as_str()) && seeds.contains(&p.seed));
            prop_assert!(n.contains(&p.n) && mu.contains(&p.mu));
            combos.insert((p.class.clone(), p.task.clone(), p.seed, p.n, p.mu.to_bits()));
        }
        prop_assert_eq!(combos.len(), jobs.len());
        // The same study written again has the same hash; one more seed changes it.
        prop_assert_eq!(study(&classes, &seeds, &n, &mu).hash(), s.hash());
        let mut more = seeds.clone();
        more.push(5000);
        prop_assert_ne!(study(&classes, &more, &n, &mu).hash(), s.hash());
    }

    #[test]
    fn a_result_file_reads_back_to_the_same_bits(
        cost in any::<f64>(),
        w_d in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY), any::<f64>()],
        per_state in proptest::collection::vec(any::<f64>(), 0..30),
        beta in any::<f64>(),
    ) {
        let s = study(&["pctr"], &[1], &[5], &[1.0]);
        let job = &s.jobs()[0];
        let opt = JobOptimum {
            beta: Some(beta),
            gamma: Some(-beta),
            betas: None,
            gammas: None,
            cost,
            per_state_costs: per_state.clone(),
            w_d,
            hover_margin_n: 1e-300,
            swarm_cost: f64::MIN_POSITIVE / 3.0,
            evaluations: 7,
            rejected: 1,
            solves: 99,
            iterations: 1,
            polish_evaluations: 4,
            polish_converged: false,
            not_converged_solves: 0,
            max_projected_gradient: 1e-9,
            status: "complete".into(),
        };
        let record = JobRecord::new(&s.hash(), job, JobOutcome::Ok(Box::new(opt)), 1.5);
        let path = std::env::temp_dir().join(format!("fahex-sweep-record-{}.json", std::process::id()));
        record.write(&path).unwrap();
        let back = JobRecord::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        prop_assert!(back.check(job).is_ok());
        let (JobOutcome::Ok(a), JobOutcome::Ok(b)) = (&record.outcome, &back.outcome) else {
            panic!("outcome changed");
        };
        let bits = |o: &JobOptimum| {
            let mut v = vec![o.cost, o.w_d, o.hover_margin_n, o.swarm_cost, o.beta.unwrap()];
            v.extend(&o.per_state_costs);
            v.into_iter().map(f64::to_bits).collect::<Vec<_>>()
        };
        // NaN payloads aside, every value comes back to the bit.
        let canon = |b: Vec<u64>| b.into_iter().map(|x| if f64::from_bits(x).is_nan() { f64::NAN.to_bits() } else { x }).collect::<Vec<_>>();
        prop_assert_eq!(canon(bits(a)), canon(bits(b)));
    }
}
