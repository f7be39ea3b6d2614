use reset_sim::object::ObjectKind;
use reset_sim::{Action, Embodiment, Grip, Pose, Scene};

#[test]
fn scratch() {
    let mut s = Scene::new(Embodiment::Robot);
    let bowl = s.add(ObjectKind::Bowl, Pose::new(0.1, 0.0, 0.0));
    let burger = s.add(ObjectKind::Burger, Pose::new(0.1, -0.15, 0.0));
    s.set_hand_pose(Pose::new(0.1, -0.15, 0.0));
    s.step(&Action::new(0.1, -0.15, 0.0, Grip::Close)).unwrap();
    for _ in 0..10 { s.step(&Action::new(0.1 + 0.064, 0.0, 0.0, Grip::Close)).unwrap(); }
    s.step(&Action::new(0.1 + 0.064, 0.0, 0.0, Grip::Open)).unwrap();
    println!("burger {:?} parent {:?}", s.object(burger).pose, s.object(burger).parent);
    // press on the bowl at its centre-left and drag it right into the wall
    s.set_hand_pose(Pose::new(0.07, 0.0, 0.0));
    s.step(&Action::new(0.07, 0.0, 0.0, Grip::Press)).unwrap();
    println!("hold {:?}", s.hand().hold);
    for t in 0..12 { s.step(&Action::new(0.29, 0.0, 0.0, Grip::Press)).unwrap();
      println!("t{t} hold {:?} bowl {:?} burger {:?} esc {}", s.hand().hold, s.object(bowl).pose, s.object(burger).pose, s.safety().escapes); }
}
