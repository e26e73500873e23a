# A hand-written task in the mpahrl format on a ReplicaCAD scene (MS-HAB's SetTable structure).
# Object and articulation names are ManiSkill's ReplicaCAD actor names; it validates without
# the assets, and runs once ReplicaCAD is downloaded.
format: mpahrl-task/1
name: set_table-replicacad-example
task: set_table
scene: {source: replicacad, build_config: v3_sc0_staging_00.scene_instance.json}
objects:
  - name: 024_bowl-0
    start_receptacle: kitchen_counter
    goal: {receptacle: table, position: [-1.2, 1.6, 0.8]}
articulations:
  - {name: kitchen_counter, joint: drawer3_joint, handle_link: drawer3, open_fraction: 0.9}
subtasks:
  - {type: navigate, target: {articulation: kitchen_counter}}
  - {type: open, articulation: kitchen_counter}
  - {type: navigate, target: {object: 024_bowl-0}}
  - {type: pick, object: 024_bowl-0}
  - {type: navigate, target: {goal_of: 024_bowl-0}}
  - {type: place, object: 024_bowl-0}
  - {type: navigate, target: {articulation: kitchen_counter}}
  - {type: close, articulation: kitchen_counter}
