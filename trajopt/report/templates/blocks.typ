// Building blocks the section templates share: the finding that opens a section, tables and
// figures from the section's data, equations tagged with the paper's numbers, and the FAILED
// notice. Strings from the data are set as text, never evaluated as markup (a controller name
// with "_" or "#" prints as written); only errata.toml, written for Typst, is evaluated.

#let accent = rgb("#1f4e79")

// The section's finding: two or three plain sentences in a tinted box.
#let findings(items) = {
  if items.len() > 0 {
    block(
      width: 100%,
      fill: rgb("#eef3f8"),
      stroke: (left: 2pt + accent),
      inset: (x: 8pt, y: 6pt),
      [#text(weight: "bold", fill: accent)[Finding.] #items.join(" ")],
    )
  }
}

// Paragraphs of plain text.
#let paras(items) = {
  for p in items [#p #parbreak()]
}

// An equation numbered as in the paper: `tag` is the paper's label, e.g. "19".
#let paper-eq(tag, body) = math.equation(block: true, numbering: _ => "(" + tag + ")", body)

// A table of the section's data: {title, caption, note, columns, cells, numeric, csv}.
#let data-table(t, size: auto) = {
  let n = t.columns.len()
  let fs = if size != auto { size } else if n > 8 { 6.8pt } else if n > 5 { 7.6pt } else { 8.5pt }
  let caption = if t.caption == "" { t.title } else { [#t.title. #t.caption] }
  figure(
    kind: table,
    caption: caption,
    {
      set text(fs)
      set par(justify: false)
      table(
        columns: n,
        align: (col, row) => if row > 0 and t.numeric.at(col) { right } else { left },
        stroke: (x, y) => (
          top: if y == 0 { 0.8pt } else if y == 1 { 0.5pt } else { 0.2pt + luma(80%) },
          bottom: 0.8pt,
        ),
        fill: (x, y) => if y == 0 { luma(93%) },
        inset: (x: 3.5pt, y: 2.6pt),
        table.header(..t.columns.map(c => text(weight: "bold", c))),
        ..t.cells.flatten(),
      )
    },
  )
  if t.note != "" {
    block(above: 0.5em, below: 1.2em, text(8pt, fill: luma(30%), t.note))
  }
}

// A figure of the section's data: {file, caption, width_in}.
#let data-figure(f) = figure(
  image(f.file, width: f.width_in * 1in),
  caption: f.caption,
)

// Tables and figures of a section in their order (what a study hands over).
#let all-tables(s) = for k in s.table_keys { data-table(s.tables.at(k)) }
#let all-figures(s) = for k in s.figure_keys { data-figure(s.figures.at(k)) }

// The generic section: finding, tables, figures, then the other paragraphs.
#let blocks(s) = {
  findings(s.findings)
  all-tables(s)
  all-figures(s)
  paras(s.text)
}

// A section that raised: its error and the end of its traceback, set verbatim.
#let failed(s) = block(
  width: 100%,
  stroke: 1.2pt + red,
  inset: 8pt,
  radius: 2pt,
  {
    text(fill: red, weight: "bold", size: 12pt)[FAILED: #s.title]
    parbreak()
    text(weight: "bold", s.error)
    parbreak()
    set text(6.5pt)
    raw(s.traceback, block: true)
    parbreak()
    text(8pt)[The other sections ran; the build raised ReportError after writing every file.]
  },
)
