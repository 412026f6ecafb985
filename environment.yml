# The conda route:  conda env create -f environment.yml && conda activate mgvn && pip install -e .
# The pip packages are those of requirements.txt (torch is pinned there so the CPU build is taken).
name: mgvn
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r requirements.txt
