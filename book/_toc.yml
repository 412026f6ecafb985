# Table of contents, laid out after the paper (Rao et al. 2021).
format: jb-book
root: intro
parts:
  - caption: Navigation with multiple goals
    numbered: true
    chapters:
      - file: chapters/01_task_and_world
      - file: chapters/02_a3c
      - file: chapters/03_multigoal_network_invdm
      - file: chapters/04_multigoal_colearning
      - file: chapters/05_ablations_fig6
  - caption: Beyond one scene
    numbered: true
    chapters:
      - file: chapters/06_multiple_scenes_fig7
      - file: chapters/07_scene_generalisation_fig8
      - file: chapters/08_reproduction_summary
  - caption: Appendices
    chapters:
      - file: chapters/appendix_performance
      - file: chapters/appendix_scaling_out
      - file: chapters/appendix_reading_the_paper
