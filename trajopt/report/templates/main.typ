// The root of every trajopt report. The data file is named by the input `data` (a path from
// the root, e.g. "/build/comparison.json"); trajopt.report writes it and compiles this file
// (by hand: typst.compile("OUT/build/main.typ", root="OUT", sys_inputs={"data": ...}), or
//   typst compile --root OUT OUT/build/main.typ --input data=/build/comparison.json).
// Each section's data names the template function that sets it (`s.template`).

#import "look.typ": report
#import "blocks.typ": blocks, failed
#import "sections/lift.typ": lift
#import "sections/lemma1.typ": lemma1
#import "sections/rigidity.typ": rigidity
#import "sections/formation.typ": formation
#import "sections/errata.typ": errata
#import "sections/study.typ": study
#import "sections/performance.typ": performance
#import "sections/scale.typ": scale

#let templates = (
  blocks: blocks,
  lift: lift,
  lemma1: lemma1,
  rigidity: rigidity,
  formation: formation,
  errata: errata,
  study: study,
  performance: performance,
  scale: scale,
)

#let doc = json(sys.inputs.data)

#show: report.with(
  title: doc.title,
  subtitle: doc.subtitle,
  author: doc.author,
  keywords: doc.keywords,
  facts: doc.facts,
  statuses: doc.sections.map(s => (title: s.title, status: s.status, seconds: s.seconds)),
)

#for s in doc.sections {
  heading(level: 1, s.title)
  if s.status == "FAILED" { failed(s) } else { templates.at(s.template)(s) }
}

// The page count, for report-summary.json (typst query <page-count>).
#context [#metadata(counter(page).final().first()) <page-count>]
