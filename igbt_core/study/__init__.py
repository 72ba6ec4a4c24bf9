"""The paper's study: the pinned case study, the dataset format, pseudo-true parameters (eq 19)
and the Monte-Carlo reproduction (Table IV, Figs 1–4)."""

from igbt_core.study.casestudy import CaseStudy as CaseStudy
from igbt_core.study.casestudy import case_study as case_study
from igbt_core.study.dataset import Dataset as Dataset
from igbt_core.study.dataset import load_dataset as load_dataset
from igbt_core.study.dataset import save_dataset as save_dataset

__all__ = ["CaseStudy", "Dataset", "case_study", "load_dataset", "save_dataset"]
