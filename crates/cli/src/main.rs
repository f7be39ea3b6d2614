use anyhow::Result;
use reset_sim::protocol::ScenarioSet;
use reset_sim::TaskId;
fn main() -> Result<()> {
    let set: ScenarioSet = std::env::args().nth(1).unwrap_or("test".into()).parse()?;
    for task in TaskId::ALL {
        let t = std::time::Instant::now();
        let r = reset_agents::eval::agent_rates(task, set, 20, 0, || {})?;
        println!(
            "{task}: {} ({:.1}s)",
            serde_json::to_string(&r)?,
            t.elapsed().as_secs_f32()
        );
    }
    Ok(())
}
