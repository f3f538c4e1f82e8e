# conda environment for purposer-lite. Mirrors pyproject.toml (a test checks they agree).
#   conda env create -f environment.yml && conda activate purposer-lite
name: purposer-lite
channels:
  - conda-forge
dependencies:
  - python>=3.10
  - pip
  - pytorch>=2.1
  - numpy>=1.24
  - scipy>=1.10
  - trimesh>=4.0
  - rtree>=1.0
  - matplotlib>=3.7
  - pillow>=9.0
  - tqdm>=4.60
  - ipywidgets>=8.0
  - pythreejs>=2.4
  - jupyterlab>=4.0
  # dev
  - pytest>=7.0
  - nbval>=0.10
  - networkx>=3.0
  - hypothesis>=6.0
  - pip:
      - playwright>=1.40
      - -e .
