"""The sections of the two reports, in order.

Each section is a :class:`~trajopt.report.content.Section`: a title and a function
``run(cfg, out_dir) -> SectionContent`` that computes through the layers below and hands plain
data to its template (``templates/sections/<name>.typ``). Adding a study to ``comparison.pdf``
is one entry: ``study_section(title, "<function of trajopt.studies>")``.
"""

from trajopt.report.content import Section
from trajopt.report.sections import errata, formation, lemma1, lift, performance, rigidity, scale
from trajopt.report.sections.study import study_section

__all__ = ["COMPARISON_SECTIONS", "PAPER_SECTIONS"]

#: Sections of paper-reproduction.pdf, in the paper's order.
PAPER_SECTIONS: list[Section] = [
    Section("Lift and the printed table", lift.section, "lift"),
    Section("Lemma 1", lemma1.section, "lemma1"),
    Section("Bearing rigidity", rigidity.section, "rigidity"),
    Section("Formation control (paper Figs. 1-4)", formation.section, "formation"),
    Section("Errata and deviations", errata.section, "errata"),
]
#: Sections of comparison.pdf.
COMPARISON_SECTIONS: list[Section] = [
    study_section("MPC horizon study", "horizon_study", "horizon"),
    study_section("Monte Carlo: convex MPC against IPOPT", "monte_carlo", "monte-carlo"),
    Section("Performance", performance.section, "performance"),
    study_section("Second-order exp-map model", "second_order_study", "second-order"),
    study_section("Plan quality", "plan_quality", "plan-quality"),
    study_section("Time to formation", "time_to_formation", "time-to-formation"),
    study_section("Monte Carlo with 7 agents", "monte_carlo_7_report", "monte-carlo-7"),
    study_section("Trap search", "trap_search_report", "trap-search"),
    Section("Scale", scale.section, "scale"),
]
