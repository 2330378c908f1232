// Section "Errata and deviations": the rows of errata.toml. Its `printed`, `used` and `why`
// fields are Typst markup written for this template (math between $...$), so they are
// evaluated; `where` and the computed `measured` sentence are plain text.
#import "../blocks.typ": findings

#let errata(s) = {
  findings(s.findings)
  [
    Each row names a place in the paper, what is printed there, what trajopt implements instead
    and why (see also docs/formulation.md, section 13). The #s.data.checks measured sentences
    were computed while this report was built. The rows are in `trajopt/report/errata.toml`
    and, as Typst source, in errata.csv beside this PDF.
  ]
  figure(
    kind: table,
    caption: [Errata and deviations from the printed paper],
    {
      set text(8pt)
      set par(justify: false)
      table(
        columns: (16%, 26%, 27%, 31%),
        stroke: (x, y) => (top: if y <= 1 { 0.6pt } else { 0.2pt + luma(75%) }, bottom: 0.6pt),
        fill: (x, y) => if y == 0 { luma(93%) },
        inset: (x: 3.5pt, y: 3pt),
        table.header(..([where], [paper prints], [we use], [why]).map(strong)),
        ..s.data.rows.map(r => (
          r.where,
          eval(r.printed, mode: "markup"),
          eval(r.used, mode: "markup"),
          [#eval(r.why, mode: "markup") #if r.measured != "" { emph(r.measured) }],
        )).flatten(),
      )
    },
  )
}
